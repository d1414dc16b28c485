"""The single-process trainer: ``Trainer(cfg, out).setup()`` then ``.train()``.

``setup`` checks the recipe and the resume rule before anything expensive (a changed config is
refused naming the keys), saves the resolved config as ``out/config.yaml``, seeds python, numpy
and torch with ``cfg.seed``, builds the system, injects LoRA from each expert's ``lora:`` node,
sets what trains (``sa_moe.train.params``) and prints the parameter table, reads or generates
the data, builds AdamW and, when ``out`` holds a checkpoint, restores the five things an exact
resume needs (weights of what trains, optimiser, schedule step, RNG states, data position).

One optimiser step (1-based ``step``):

1. ``lr = schedule.lr_at(step)`` (closed form);
2. the step's batch (``BatchSampler.batch(step - 1)``) is split into micro-batches of one mode;
3. each micro-batch: ``TrainingExample.encode`` (the trainable front end, with gradients) ->
   ``SequenceBuilder.build`` -> ``SAMoE`` (bf16 autocast on CUDA) -> cross-entropy summed over
   its targets, divided by the targets of the whole batch, ``backward``: the gradient of the
   batch's token-mean loss, whatever the micro-batching;
4. gradient clipping at ``max_grad_norm``, ``AdamW.step``.

Every ``log_every`` steps a line goes to ``out/metrics.jsonl``; every ``val_every`` the
validation loss is added; every ``save_every`` (and at the last step) a checkpoint is written.
"""

from __future__ import annotations

import json
import os
import random
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from omegaconf import DictConfig
from rich.console import Console

from sa_moe.errors import SaMoeError
from sa_moe.train import checkpoint as ckpt
from sa_moe.train.data import (
    BatchSampler,
    EpisodeSet,
    generate_dataset,
    micro_batches,
    training_builder,
)
from sa_moe.train.params import (
    TrainParam,
    absent_kinds,
    apply_lora_from_config,
    collect_parameters,
    optimizer_groups,
    parameter_table,
    set_trainable_kinds,
    trainable_modules,
)
from sa_moe.train.recipe import RESUMABLE_CHANGES, Recipe, TrainConfigError

METRICS = "metrics.jsonl"
TENSORBOARD = "tensorboard"
CONFIG = "config.yaml"
IGNORE_INDEX = -100


class TrainError(SaMoeError, RuntimeError):
    """A training run that cannot go on (names what happened and the way out)."""


# ---------------------------------------------------------------------------- losses
class LossSums:
    """Summed cross-entropy and target counts: overall, per expert and per task."""

    def __init__(self) -> None:
        self.sum = 0.0
        self.count = 0
        self.rows = 0
        self.experts: dict[str, list[float]] = {}
        self.tasks: dict[str, list[float]] = {}

    def add(self, other: dict[str, Any]) -> None:
        self.sum += other["sum"]
        self.count += other["count"]
        self.rows += other["rows"]
        for key, table in (("experts", self.experts), ("tasks", self.tasks)):
            for name, (s, n) in other[key].items():
                t = table.setdefault(name, [0.0, 0])
                t[0] += s
                t[1] += n

    def metrics(self, prefix: str = "") -> dict[str, float]:
        """``{prefix}loss``, ``{prefix}loss/<expert>``, ``{prefix}loss/<task>`` (token means)."""
        out = {f"{prefix}loss": self.sum / max(self.count, 1)}
        for name, (s, n) in list(self.experts.items()) + list(self.tasks.items()):
            if n:
                out[f"{prefix}loss/{name}"] = s / n
        return out


def sequence_losses(
    model: torch.nn.Module, out: Any, labels: torch.Tensor, tasks: Sequence[str]
) -> tuple[torch.Tensor, dict[str, Any]]:
    """(summed cross-entropy [scalar, with grad], its breakdown) of one forward.

    out: ``SAMoEOutput`` (``return_logits=False``: each expert's head runs on its target rows
    only); labels: [B, T]; tasks: the task of each of the B items. The breakdown holds ``sum``,
    ``count``, ``rows`` (real input rows) and ``experts`` / ``tasks``: name -> (sum, count).
    """
    B, T = labels.shape
    flat = labels.reshape(-1)
    total = flat.new_zeros((), dtype=torch.float32)
    per_item = torch.zeros(B, dtype=torch.float64)
    per_count = torch.zeros(B, dtype=torch.long)
    experts: dict[str, tuple[float, int]] = {}
    for e, (expert, idx) in enumerate(zip(model.experts, out.index, strict=True)):
        lab = flat.index_select(0, idx)
        keep = lab != IGNORE_INDEX
        n = int(keep.sum())
        if n == 0:
            continue
        logits = expert.logits(out.hidden_states[e][keep]).float()  # family scaling, soft-caps
        ce = F.cross_entropy(logits, lab[keep], reduction="none")
        s = ce.sum()
        total = total + s
        experts[expert.name] = (float(s.detach()), n)
        item = (idx[keep] // T).cpu()
        per_item.index_add_(0, item, ce.detach().double().cpu())
        per_count.index_add_(0, item, torch.ones_like(item))
    by_task: dict[str, list[float]] = {}
    for b, task in enumerate(tasks):
        t = by_task.setdefault(task, [0.0, 0])
        t[0] += float(per_item[b])
        t[1] += int(per_count[b])
    breakdown = {
        "sum": float(total.detach()),
        "count": int(per_count.sum()),
        "experts": experts,
        "tasks": {k: (v[0], int(v[1])) for k, v in by_task.items()},
    }
    return total, breakdown


# ---------------------------------------------------------------------------- the trainer
def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise TrainConfigError(
            f"train.device={name} but CUDA is not available; use train.device=cpu"
        )
    return torch.device(name)


def seed_everything(seed: int) -> None:
    """Seed python's, numpy's and torch's global RNGs."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


class Trainer:
    """One training run into ``out`` (see the module docstring for the lifecycle).

    on_step: called with each step's metrics (after logging and saving), e.g. by tests.
    ``rank``, ``world``, ``_barrier``, ``_select_device``, ``_parallelize`` and ``_load`` are the
    single-process side of what ``sa_moe.train.distributed.DistributedTrainer`` overrides.
    """

    rank: int = 0
    world: int = 1
    #: what ``setup`` builds (``sa_moe.build.build`` parts); stage 3 adds ``voice``
    build_parts: tuple[str, ...] = ("model", "tokenizers", "encoders", "modalities", "layout")
    #: whether the step's loss is the speech output's (stage 3) rather than the experts' text/action
    trains_speech_output: bool = False

    def __init__(
        self,
        cfg: DictConfig,
        out: str | Path,
        console: Console | None = None,
        *,
        on_step: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.out = Path(out)
        self.console = console or Console(width=140)
        self.on_step = on_step
        self.recipe = Recipe.from_config(cfg.train)
        if self.recipe.stage == 3 and not self.trains_speech_output:
            raise TrainConfigError(
                f"train.stage=3 trains the speech output, which {type(self).__name__} does not; "
                "run it with sa_moe.train.stage3.Stage3Trainer (sa-moe train picks it by the stage)"
            )
        self.step = 0
        self.history: list[dict[str, Any]] = []
        self.resumed_from: Path | None = None

    # ---- what several processes change ------------------------------------------------------
    @property
    def is_main(self) -> bool:
        """Whether this process writes the run's files (rank 0)."""
        return self.rank == 0

    def _barrier(self) -> None:
        """Wait for every rank (one process: nothing to wait for)."""

    def _select_device(self, name: str) -> torch.device:
        return _device(name)

    def _parallelize(self) -> None:
        """Wrap the model for several processes, before the optimiser (one process: nothing)."""

    def _load(self, path: Path) -> ckpt.Loaded:
        """Restore checkpoint ``path`` into the trained parameters and the optimiser."""
        return ckpt.load_checkpoint(path, self.params, self.optimizer)

    # ---- setup ------------------------------------------------------------------------------
    def notice(self, msg: str) -> None:
        """Print one notice line."""
        self.console.print(f"notice: {msg}", highlight=False, markup=False)

    def _check_resume(self) -> tuple[Path, dict[str, Any]] | None:
        r = self.recipe
        root = self.out / ckpt.CHECKPOINTS
        if r.resume == "none":
            steps = ckpt.checkpoint_steps(root)
            if steps:
                raise TrainConfigError(
                    f"out={self.out} holds checkpoints (up to step {steps[0]}) and "
                    "train.resume=none; resume with train.resume=auto, or choose another out="
                )
            return None
        where = self.out if r.resume == "auto" else Path(r.resume)
        if r.resume != "auto" and not where.exists():
            raise TrainConfigError(f"train.resume={r.resume}: no such directory")
        found = ckpt.find_checkpoint(where, warn=self.notice)
        if found is None:
            if r.resume != "auto":
                raise TrainConfigError(
                    f"train.resume={r.resume} holds no complete checkpoint; give a training out "
                    "or one of its checkpoints/<step> directories"
                )
            return None
        path, _ = found
        diffs = ckpt.config_differences(
            ckpt.read_config(path), self.config, allowed=RESUMABLE_CHANGES
        )
        if diffs:
            raise ckpt.ResumeConfigError(
                f"cannot resume {path}: the config differs in {len(diffs)} key(s): "
                f"{'; '.join(diffs)}. Only {', '.join(RESUMABLE_CHANGES)} may change on "
                "resume; restore them, or start a new run with another out= (or train.resume=none "
                "in an empty out)"
            )
        return found

    def setup(self) -> Trainer:
        """Everything before the first step (checks first, then the build, data, optimiser)."""
        from sa_moe.build import build
        from sa_moe.runtime.threads import use_streaming_threads

        r = self.recipe
        self.config = ckpt.resolved_config(self.cfg)
        self.config_text = ckpt.config_yaml(self.config)
        self.out.mkdir(parents=True, exist_ok=True)
        found = self._check_resume()
        init_chain: list[Path] = []
        self.init_step: str | None = None
        if r.init is not None:
            resumed_init = ckpt.recorded_init_step(found[0]) if found is not None else None
            if resumed_init is not None:  # a resumed run keeps the very step it started from
                found_init = (Path(resumed_init), {})
            else:
                found_init = ckpt.find_checkpoint(Path(r.init), warn=self.notice)
            if found_init is None:
                raise TrainConfigError(
                    f"train.init={r.init} holds no complete checkpoint; give a training out or "
                    "one of its checkpoints/<step> directories"
                )
            #: the step directory train.init resolved to: recorded in every checkpoint, so
            #: loading it later follows that step even when the earlier run trained on
            self.init_step = str(found_init[0].resolve())
            # its own train.init chain (what it did not train), checked before the build
            init_chain = [*ckpt.init_paths(found_init[0]), found_init[0]]
        if self.is_main:
            ckpt.atomic_write_text(self.out / CONFIG, self.config_text)
        self.threads = use_streaming_threads(r.threads)
        self.device = self._select_device(r.device)
        self.autocast = r.precision == "bf16" and self.device.type == "cuda"
        if r.precision == "bf16" and not self.autocast:
            self.notice("train.precision=bf16 runs in fp32 on CPU (bf16 autocast is for CUDA)")
        seed_everything(int(self.cfg.get("seed") or 0))

        self._open_tensorboard(None if found is None else int(found[0].name))
        system = build(self.cfg, parts=self.build_parts)
        self.system = system
        apply_lora_from_config(system, self.cfg, r)
        self.params: list[TrainParam] = set_trainable_kinds(system, r)
        every = collect_parameters(system, r.trainable)
        for path in init_chain:
            loaded, unknown = ckpt.load_weights(path, every)
            self.console.print(f"init: {len(loaded)} tensors from {path}", highlight=False)
            if unknown:
                self.notice(f"{len(unknown)} tensors of {path} are not in this system")
        self.console.print(parameter_table(every, r.trainable))
        for kind in absent_kinds(every, r.trainable):
            self.notice(f"train.trainable names {kind!r}, which this system does not have")
        for m in trainable_modules(system):
            m.to(self.device)

        self._data()
        self._parallelize()
        self.optimizer = torch.optim.AdamW(
            optimizer_groups(self.params, r.weight_decay),
            lr=r.schedule.lr_at(1),
            betas=r.betas,
            eps=r.eps,
        )
        metrics = self.out / METRICS
        if found is not None:
            path, _ = found
            loaded = self._load(path)
            self._check_position(loaded)
            self.step = loaded.step
            self.resumed_from = path
            kept = []
            if metrics.is_file():
                for line in metrics.read_text().splitlines():
                    if line.strip() and json.loads(line).get("step", 0) <= self.step:
                        kept.append(line)
            if self.is_main:
                ckpt.atomic_write_text(metrics, "".join(k + "\n" for k in kept))
            self.history = [json.loads(k) for k in kept]
            self.console.print(f"resumed from {path} (step {self.step})", highlight=False)
        elif self.is_main:
            ckpt.atomic_write_text(metrics, "")
        self.step_first = self.step + 1
        return self

    def _data(self) -> None:
        r, cfg = self.recipe, self.cfg
        data_cfg = cfg.get("data") or {}
        roots, val_roots = list(r.data), list(r.val_data)
        if not roots:
            if not r.tasks:
                raise TrainConfigError(
                    "no train.data and train.tasks is null: nothing to generate; pass "
                    "train.data=[DIR] or 'train.tasks={asr: 1.0}'"
                )
            env = str(cfg.env._plugin_) if cfg.get("env") is not None else None
            gen = {
                "env": env,
                "image_size": int(data_cfg.get("image_size", 64)),
                "workers": data_cfg.get("workers", "auto"),
            }
            self.console.print(
                f"generating {r.episodes} training episodes of {r.tasks} into {self.out / 'data'}",
                highlight=False,
            )
            roots = [str(self.out / "data")]
            val = not val_roots and r.val_episodes > 0
            if val:
                val_roots = [str(self.out / "data_val")]
            if self.is_main:  # one process generates; the others read what it wrote
                generate_dataset(self.out / "data", r.tasks, r.episodes, "train", **gen)
                if val:
                    generate_dataset(
                        self.out / "data_val", r.tasks, r.val_episodes, "validation", **gen
                    )
            self._barrier()
        tasks = list(r.tasks) if r.tasks else None
        # rank 0 builds the token caches; the others open them after it
        cache = r.cache == "auto"
        if not self.is_main:
            self._barrier()
        self.data = EpisodeSet(
            roots,
            self.system,
            tasks=tasks,
            cache=cache,
            notice=self.notice,
            build_cache=self.is_main,
            history=self.recipe.history,
        )
        if self.data.dropped:
            self.notice(f"episodes of tasks not in train.tasks are skipped: {self.data.dropped}")
        counts = self.data.task_counts()
        if r.tasks:
            lacking = [t for t in r.tasks if t not in counts]
            if lacking:
                self.notice(f"train.tasks names {lacking}, which the data does not hold")
        self.val = (
            EpisodeSet(
                val_roots,
                self.system,
                tasks=tasks,
                cache=cache,
                notice=self.notice,
                build_cache=self.is_main,
                history=self.recipe.history,
            )
            if val_roots
            else None
        )
        if self.is_main:
            self._barrier()
        if self.val is None and r.val_every:
            self.notice("no validation data (train.val_data): no val/loss")
        self._filter_data()
        self._make_sampler()
        counts = self.data.task_counts()
        self.console.print(
            f"data: {len(self.data)} episodes {counts}, {self.sampler.steps_per_epoch} steps per "
            f"epoch of {r.batch_size}; validation: {len(self.val) if self.val else 0} episodes",
            highlight=False,
        )

    def _filter_data(self) -> None:
        """Drop the indexed episodes this trainer cannot learn from (stage 3: those with no
        spoken answer); the base trainer keeps every one."""

    def _make_sampler(self) -> None:
        """The batch order over ``self.data.refs`` (seeded, mixture-weighted, bucketed)."""
        r = self.recipe
        self.sampler = BatchSampler(
            self.data.refs,
            r.batch_size,
            seed=int(self.cfg.get("seed") or 0),
            weights=r.tasks,
            bucket_batches=r.bucket_batches,
            rank=self.rank,
            world=self.world,
        )

    def _open_tensorboard(self, resume_step: int | None = None) -> None:
        """``train.tensorboard=true``: a ``SummaryWriter`` into ``out/tensorboard`` (rank 0),
        checked before the build so a missing package costs nothing; a resumed run purges the
        events logged after its checkpoint (as ``metrics.jsonl`` is cut back)."""
        self.tb = None
        if not self.recipe.tensorboard or not self.is_main:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:
            raise TrainConfigError(
                f"train.tensorboard=true needs the tensorboard package ({exc}); pip install "
                "'sa-moe[tensorboard]' (or tensorboard), or leave train.tensorboard=false: "
                "out/metrics.jsonl has the same numbers"
            ) from None
        purge = None if resume_step is None else resume_step + 1
        self.tb = SummaryWriter(log_dir=str(self.out / TENSORBOARD), purge_step=purge)

    def _data_fingerprint(self) -> dict[str, Any]:
        return {
            "train": self.data.fingerprint(),
            "val": self.val.fingerprint() if self.val is not None else [],
        }

    def _check_position(self, loaded: ckpt.Loaded) -> None:
        saved = loaded.state.get("data", {})
        now = self._data_fingerprint()
        if saved.get("fingerprint") != now:
            raise ckpt.CheckpointError(
                f"checkpoint {loaded.path} was trained on other data ({saved.get('fingerprint')}) "
                f"than this run reads ({now}); resume on the same datasets, or start a new run"
            )
        epoch, offset = self.sampler.position(loaded.step)
        if [saved.get("epoch"), saved.get("offset")] != [epoch, offset]:
            raise ckpt.CheckpointError(
                f"checkpoint {loaded.path}: data position epoch {saved.get('epoch')} offset "
                f"{saved.get('offset')}, this run's batches put step {loaded.step} at epoch "
                f"{epoch} offset {offset}; the batch settings differ"
            )

    # ---- steps ------------------------------------------------------------------------------
    def _forward(self, data: EpisodeSet, items: Sequence[int]) -> tuple[torch.Tensor, dict]:
        refs = [data.refs[i] for i in items]
        mode = refs[0].mode
        exs = [data.example(i) for i in items]
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=self.autocast):
            timelines = [ex.encode(self.system) for ex in exs]
            builder = training_builder(self.system, mode, self.recipe.history)
            batch = builder.build(timelines).to(self.device)
            out = self.system.model(**batch.model_inputs(), return_logits=False)
            loss, parts = sequence_losses(
                self.system.model, out, batch.labels, [r.task for r in refs]
            )
        parts["rows"] = int(batch.attention_mask.sum())
        want = sum(r.targets for r in refs)
        if parts["count"] != want:
            raise TrainError(
                f"a batch of {[(r.dataset, r.index) for r in refs]} has {parts['count']} targets, "
                f"its index {want}: the episodes changed since they were indexed"
            )
        return loss, parts

    def _set_mode(self, train: bool) -> None:
        for m in trainable_modules(self.system):
            m.train(train)

    def train_step(self, step: int) -> dict[str, Any]:
        """Run optimiser step ``step`` (1-based); returns its metrics."""
        r = self.recipe
        t0 = time.perf_counter()
        lr = r.schedule.lr_at(step)
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        self._set_mode(True)
        batch = self.sampler.batch(step - 1)
        total = sum(self.data.refs[i].targets for i in batch)
        sums = LossSums()
        for items in micro_batches(self.data.refs, batch, r.micro_batch_size):
            loss, parts = self._forward(self.data, items)
            (loss / max(total, 1)).backward()
            sums.add(parts)
        return self._finish_step(step, lr, t0, sums)

    def _reduce(self, sums: LossSums) -> LossSums:
        """The step's loss sums over every process (one process: as they are)."""
        return sums

    def _finish_step(self, step: int, lr: float, t0: float, sums: LossSums) -> dict[str, Any]:
        """After the backward passes of step ``step``: clip, check, step the optimiser; returns
        the step's metrics (``_reduce``d over processes)."""
        r = self.recipe
        grads = [tp.param for tp in self.params if tp.param.grad is not None]
        if step == self.step_first:
            none = [tp.name for tp in self.params if tp.param.grad is None]
            if none:
                self.notice(
                    f"{len(none)} trainable tensors got no gradient in step {step} (e.g. "
                    f"{none[:3]}); they do not take part in the loss"
                )
        if r.max_grad_norm is not None:
            norm_t = torch.nn.utils.clip_grad_norm_(grads, r.max_grad_norm)
        else:
            norm_t = torch.nn.utils.get_total_norm([g.grad for g in grads])
        # a sharded (FSDP) norm is a DTensor: its full value
        norm = float(norm_t.full_tensor() if hasattr(norm_t, "full_tensor") else norm_t)
        if not np.isfinite(norm):
            raise TrainError(
                f"step {step}: the gradient norm is {norm}; lower train.optimizer.lr or check "
                "the data (the last checkpoint is intact)"
            )
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        total = self._reduce(sums)
        seconds = time.perf_counter() - t0
        epoch, _ = self.sampler.position(step - 1)
        return {
            "step": step,
            "epoch": epoch,
            **total.metrics(),
            "lr": lr,
            "grad_norm": norm,
            "tokens": total.rows,
            "tokens_per_s": total.rows / seconds,
            "seconds": seconds,
        }

    def validate(self) -> dict[str, float]:
        """``val/loss`` (and per expert / task) over the validation episodes, no gradients."""
        if self.val is None:
            return {}
        self._set_mode(False)
        sums = LossSums()
        with torch.no_grad():
            for items in micro_batches(
                self.val.refs, range(len(self.val)), self.recipe.micro_batch_size
            ):
                _, parts = self._forward(self.val, items)
                sums.add(parts)
        self._set_mode(True)
        return sums.metrics("val/")

    def save(self, step: int) -> Path:
        """Checkpoint ``step`` into ``out/checkpoints/<step>/``."""
        epoch, offset = self.sampler.position(step)
        state = {
            "data": {"epoch": epoch, "offset": offset, "fingerprint": self._data_fingerprint()},
            "schedule": {"step": step, "lr": self.recipe.schedule.lr_at(step)},
            "metrics": self.history[-1] if self.history else {},
        }
        if self.init_step is not None:
            state["init_step"] = self.init_step
        return ckpt.save_checkpoint(
            self.out, step, self.params, self.optimizer, state, self.config_text, self.recipe.keep
        )

    def _log(self, metrics: dict[str, Any]) -> None:
        if not self.is_main:
            return
        with open(self.out / METRICS, "a") as f:
            f.write(json.dumps(metrics) + "\n")
            f.flush()
            os.fsync(f.fileno())
        if getattr(self, "tb", None) is not None:
            step = int(metrics.get("step", self.step))
            for k, v in metrics.items():
                if k != "step" and isinstance(v, int | float) and not isinstance(v, bool):
                    self.tb.add_scalar(k, float(v), step)
            self.tb.flush()

    def train(self) -> list[dict[str, Any]]:
        """Steps ``step + 1 .. max_steps``; returns every logged metrics line of the run."""
        r = self.recipe
        if self.step >= r.max_steps:
            self.notice(f"the run is at step {self.step} of train.max_steps={r.max_steps}: done")
            return self.history
        self.step_first = self.step + 1
        bar = _progress(self.console, r.progress)
        task = None
        if bar is not None:
            bar.start()
            task = bar.add_task(
                "train", total=r.max_steps, completed=self.step, loss=float("nan"), tps=0.0
            )
        try:
            if self.step == 0 and self.val is not None and r.val_every:
                before = {"step": 0, **self.validate()}  # the validation loss before training
                self._log(before)
                self.history.append(before)
            for step in range(self.step + 1, r.max_steps + 1):
                metrics = self.train_step(step)
                last = step == r.max_steps
                if self.val is not None and r.val_every and (step % r.val_every == 0 or last):
                    metrics.update(self.validate())
                if step % r.log_every == 0 or last or "val/loss" in metrics:
                    self._log(metrics)
                    self.history.append(metrics)
                self.step = step
                if step % r.save_every == 0 or last:
                    self.save(step)
                if bar is not None:
                    bar.update(
                        task, completed=step, loss=metrics["loss"], tps=metrics["tokens_per_s"]
                    )
                if self.on_step is not None:
                    self.on_step(metrics)
        finally:
            if bar is not None:
                bar.stop()
            if getattr(self, "tb", None) is not None:
                self.tb.flush()
        return self.history


def _progress(console: Console, enabled: bool) -> Any:
    if not enabled:
        return None
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("loss {task.fields[loss]:.4f}"),
        TextColumn("{task.fields[tps]:,.0f} tok/s"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
    )


def train(cfg: DictConfig, out: str | Path, console: Console | None = None) -> Trainer:
    """Set up and run a training run into ``out``; returns the finished ``Trainer`` (stages 1
    and 2; stage 3 is ``sa_moe.train.stage3.Stage3Trainer``)."""
    trainer = Trainer(cfg, out, console).setup()
    trainer.train()
    return trainer


__all__ = [
    "LossSums",
    "TrainError",
    "Trainer",
    "seed_everything",
    "sequence_losses",
    "train",
]
