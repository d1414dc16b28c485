"""Training on several processes: ``torchrun`` (or SLURM tasks) with DDP or FSDP2.

    torchrun --nproc_per_node=2 -m sa_moe.cli train experiment=ellsa train=tiny out=runs/ddp
    torchrun --nproc_per_node=8 -m sa_moe.cli train ... train.strategy=fsdp out=runs/fsdp

``sa-moe train`` sees ``RANK``/``WORLD_SIZE``/``LOCAL_RANK`` (``DistEnv.from_environ``; in a
SLURM job of several tasks that Hydra's submitit launcher started, submitit's
``TorchDistributedEnvironment`` sets them) and runs a ``DistributedTrainer``:

- every rank builds the same system from the same seed (the initial weights of one process; a
  checksum proves it), then reseeds its own RNGs (rank 0 keeps the single-process stream);
- step ``s`` reads the global batch one process would read; rank ``r`` takes items ``r, r + N,
  ...`` as ``rank_micro_batches`` (every rank runs as many forwards, so collectives pair up) and
  backpropagates ``loss_sum * N / targets_of_the_global_batch``: with gradients averaged over
  ranks that is the gradient of the global batch's token-mean loss, as one process computes it;
- gradient accumulation: ``DDP.no_sync`` / FSDP's ``set_requires_gradient_sync(False)`` on all
  but the last micro-batch; clipping over the global gradient; losses summed over ranks;
- rank 0 writes ``metrics.jsonl``, prints, generates missing data and builds token caches.

DDP wraps ``TrainModule`` (the model and every part with parameters) with
``find_unused_parameters=True``: which experts run depends on each rank's data. Its checkpoints
are the single-process ones (rank 0 writes them) plus each rank's RNG states.

FSDP2 (``train.strategy=fsdp``): ``fully_shard`` on every decoder layer of each expert, then on
the root ``TrainModule``, with an explicit device mesh (gloo on CPU, NCCL on CUDA) and a
``MixedPrecisionPolicy`` of the recipe's precision (bf16 parameters, fp32 reductions, on CUDA
only). The SA-MoE joint layer calls the pieces of each decoder layer (its norms, projections and
MLP) rather than the layer, and an expert without tokens on a rank skips them, so FSDP's
per-layer hooks would never fire, or fire on some ranks only. The trainer therefore gathers every
layer explicitly (``unshard()``, the same collectives on every rank whatever its data) before a
step's forwards and lets FSDP reduce-scatter and reshard after the last backward: parameters,
gradients and optimizer state are sharded between steps, the parameters are whole during a step.
Checkpoints hold the sharded trained weights and optimizer state as DCP (``dcp/``) plus the trained
weights gathered on rank 0 (``model.safetensors``, what ``train.init`` and export read).
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from omegaconf import DictConfig
from rich.console import Console
from safetensors.torch import save_file
from torch import nn

from sa_moe.errors import SaMoeError
from sa_moe.train import checkpoint as ckpt
from sa_moe.train.data import EpisodeSet, micro_batches, rank_micro_batches
from sa_moe.train.loop import LossSums, Trainer, seed_everything
from sa_moe.train.params import TrainParam, collect_parameters, trainable_modules
from sa_moe.train.recipe import TrainConfigError


class DistributedError(SaMoeError, RuntimeError):
    """A multi-process run that cannot start or go on (names what and the way out)."""


# ---------------------------------------------------------------------------- the launch
@dataclass(frozen=True)
class DistEnv:
    """A process's place in a multi-process run: ``rank`` of ``world``, ``local_rank`` on
    its node (the CUDA device it drives)."""

    rank: int
    world: int
    local_rank: int

    @classmethod
    def from_environ(cls, environ: Mapping[str, str] | None = None) -> DistEnv | None:
        """The run torchrun (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``) or a submitit SLURM job of
        several tasks (``SUBMITIT_EXECUTOR=slurm``, ``SLURM_NTASKS`` > 1) started; None for one
        process (a world of 1 runs as one process)."""
        env = os.environ if environ is None else environ
        submitit = env.get("SUBMITIT_EXECUTOR") == "slurm"
        if "RANK" not in env and submitit and int(env.get("SLURM_NTASKS", "1") or 1) > 1:
            env = _slurm_environ(environ is None)
        if "RANK" not in env or "WORLD_SIZE" not in env:
            return None
        try:
            rank, world = int(env["RANK"]), int(env["WORLD_SIZE"])
            local = int(env.get("LOCAL_RANK", rank))
        except ValueError:
            raise DistributedError(
                f"RANK={env.get('RANK')!r}, WORLD_SIZE={env.get('WORLD_SIZE')!r}, "
                f"LOCAL_RANK={env.get('LOCAL_RANK')!r} are not integers; launch with torchrun"
            ) from None
        if world <= 1:
            return None
        if not 0 <= rank < world:
            raise DistributedError(f"RANK={rank} outside WORLD_SIZE={world}; launch with torchrun")
        return cls(rank, world, local)


def _slurm_environ(export: bool) -> Mapping[str, str]:
    """RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR/PORT of a SLURM task, through submitit (the
    ``slurm`` extra); exported into ``os.environ`` when ``export``."""
    try:
        from submitit.helpers import TorchDistributedEnvironment
    except ImportError:
        raise DistributedError(
            f"a SLURM job of {os.environ.get('SLURM_NTASKS')} tasks without RANK/WORLD_SIZE: "
            "install the slurm extra (pip install 'sa-moe[slurm]') for Hydra's submitit "
            "launcher, or start each node with torchrun"
        ) from None
    denv = TorchDistributedEnvironment()
    if export:
        denv.export()
    return {
        "RANK": str(denv.rank),
        "WORLD_SIZE": str(denv.world_size),
        "LOCAL_RANK": str(denv.local_rank),
    }


def strategy_of(name: str) -> str:
    """``train.strategy`` -> ``ddp`` | ``fsdp`` (``auto`` is DDP)."""
    return "ddp" if name == "auto" else name


def device_type(name: str) -> str:
    """``cuda`` or ``cpu`` for ``train.device`` (``auto``: cuda when available)."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return "cuda" if name.startswith("cuda") else "cpu"


@contextlib.contextmanager
def process_group(env: DistEnv, kind: str) -> Iterator[None]:
    """``init_process_group`` for ``env`` (gloo on CPU, NCCL on CUDA; the address from
    ``MASTER_ADDR``/``MASTER_PORT``), destroyed on exit. An existing group is kept as it is."""
    if dist.is_initialized():
        yield
        return
    if kind == "cuda":
        torch.cuda.set_device(env.local_rank)
        dist.init_process_group(
            "nccl",
            rank=env.rank,
            world_size=env.world,
            device_id=torch.device("cuda", env.local_rank),
        )
    else:
        dist.init_process_group("gloo", rank=env.rank, world_size=env.world)
    try:
        yield
    finally:
        dist.destroy_process_group()


def broadcast(value: Any) -> Any:
    """Rank 0's ``value`` on every rank."""
    box = [value]
    dist.broadcast_object_list(box, src=0)
    return box[0]


# ---------------------------------------------------------------------------- the root module
class TrainModule(nn.Module):
    """What every rank wraps: the SA-MoE model and each part with parameters (encoders, the
    speech front end, a speech output), so DDP and FSDP see all that trains.

    ``forward(data, items)`` is ``loss_fn(data, items)``: one micro-batch's summed loss and its
    breakdown (``Trainer._forward``), computed inside the wrapper's forward so its hooks run.
    """

    def __init__(self, model: nn.Module, parts: Sequence[nn.Module], loss_fn: Callable) -> None:
        super().__init__()
        self.model = model
        self.parts = nn.ModuleList(parts)
        self._loss_fn = loss_fn

    def forward(self, data: EpisodeSet, items: Sequence[int]) -> tuple[torch.Tensor, dict]:
        return self._loss_fn(data, items)


def _sums_doc(sums: LossSums) -> dict[str, Any]:
    return {
        "sum": sums.sum,
        "count": sums.count,
        "rows": sums.rows,
        "experts": {k: tuple(v) for k, v in sums.experts.items()},
        "tasks": {k: tuple(v) for k, v in sums.tasks.items()},
    }


def gather_sums(sums: LossSums, world: int) -> LossSums:
    """Every rank's loss sums added up (in rank order: the same numbers on every rank)."""
    docs: list[Any] = [None] * world
    dist.all_gather_object(docs, _sums_doc(sums))
    out = LossSums()
    for doc in docs:
        out.add(doc)
    return out


# ---------------------------------------------------------------------------- the trainer
class DistributedTrainer(Trainer):
    """``Trainer`` on rank ``env.rank`` of ``env.world`` processes (a process group must be up).

    See the module docstring; ``strategy`` is ``ddp`` or ``fsdp`` (``train.strategy``).
    """

    def __init__(
        self,
        cfg: DictConfig,
        out: str | Path,
        console: Console | None = None,
        *,
        env: DistEnv,
        on_step: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        if not dist.is_initialized():
            raise DistributedError(
                "DistributedTrainer needs a process group; use sa_moe.train.distributed."
                "process_group(env, kind) (sa-moe train does under torchrun)"
            )
        if dist.get_world_size() != env.world:
            raise DistributedError(
                f"the process group has {dist.get_world_size()} ranks, WORLD_SIZE={env.world}"
            )
        quiet = Console(quiet=True)
        super().__init__(cfg, out, console if env.rank == 0 else quiet, on_step=on_step)
        self.env = env
        self.rank, self.world = env.rank, env.world
        self.strategy = strategy_of(self.recipe.strategy)
        self._layers: list[Any] = []
        self._fqn: dict[str, str] = {}

    # ---- hooks of Trainer ------------------------------------------------------------------
    def _barrier(self) -> None:
        dist.barrier()

    def _select_device(self, name: str) -> torch.device:
        if device_type(name) == "cuda":
            if not torch.cuda.is_available():
                raise TrainConfigError(
                    f"train.device={name} but CUDA is not available; use train.device=cpu"
                )
            return torch.device("cuda", self.env.local_rank)
        return torch.device("cpu")

    def _parallelize(self) -> None:
        """Check the ranks built the same weights, reseed per rank, wrap for DDP or FSDP2."""
        self._check_same_weights()
        if self.rank:  # rank 0 keeps the single-process RNG stream
            seed_everything(int(self.cfg.get("seed") or 0) + 1_000_003 * self.rank)
        parts = trainable_modules(self.system)[1:]
        self.root = TrainModule(self.system.model, parts, self._forward)
        self.console.print(
            f"distributed: {self.strategy.upper()} over {self.world} processes "
            f"({dist.get_backend()}), {self.recipe.batch_size // self.world} episodes per rank "
            "and step",
            highlight=False,
        )
        if self.strategy == "ddp":
            from torch.nn.parallel import DistributedDataParallel

            self.engine = DistributedDataParallel(
                self.root,
                device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=True,  # experts without tokens on a rank get no gradient
                forward_sync_buffers=False,  # buffers are constants (RoPE tables)
            )
            return
        self._shard()

    def _check_same_weights(self) -> None:
        total = torch.zeros((), dtype=torch.float64)
        for tp in self.params:
            total += tp.param.detach().double().sum().cpu()
        sums: list[Any] = [None] * self.world
        dist.all_gather_object(sums, float(total))
        if len(set(sums)) != 1:
            raise DistributedError(
                f"the ranks built different initial weights (sums {sums}); every rank must build "
                "from the same config and seed: check that no plugin seeds from the process"
            )

    def _shard(self) -> None:
        from torch.distributed.device_mesh import init_device_mesh
        from torch.distributed.fsdp import MixedPrecisionPolicy, fully_shard

        mesh = init_device_mesh(self.device.type, (self.world,))
        mp = (
            MixedPrecisionPolicy(param_dtype=torch.bfloat16, reduce_dtype=torch.float32)
            if self.autocast
            else MixedPrecisionPolicy()
        )
        names = [tp.name for tp in self.params]
        units: list[tuple[str, nn.Module]] = []
        for expert in self.system.model.experts:
            for i, layer in enumerate(expert.layers):
                units.append((f"experts.{expert.name}.layers.{i}", layer))
        for where, layer in units:
            _check_unit_dtypes(where, layer)
            fully_shard(layer, mesh=mesh, mp_policy=mp)
            self._layers.append(layer)
        _check_unit_dtypes("the root (embeddings, heads, norms, encoders, adapters)", self.root)
        fully_shard(self.root, mesh=mesh, mp_policy=mp)
        # a trainable tensor without a gradient on one rank still takes part in the reduce
        self.root.set_reduce_scatter_unused_params(True)
        self.engine = self.root
        # fully_shard replaced every parameter by a sharded one: collect them again
        by_name = {tp.name: tp for tp in collect_parameters(self.system, self.recipe.trainable)}
        self.params = [by_name[n] for n in names]
        fqn_of = {id(p): n for n, p in self.root.named_parameters()}
        self._fqn = {tp.name: fqn_of[id(tp.param)] for tp in self.params}

    def _load(self, path: Path) -> ckpt.Loaded:
        path = Path(path)
        dcp = ckpt.is_dcp(path)
        if (self.strategy == "fsdp") != dcp:
            wrote = "FSDP (a DCP checkpoint)" if dcp else "DDP or one process"
            want = "train.strategy=fsdp" if dcp else "train.strategy=ddp (or one process)"
            raise ckpt.CheckpointError(
                f"checkpoint {path} was written by {wrote}, this run uses "
                f"{self.strategy.upper()}; resume it with {want}, or start a new run from its "
                f"weights with train.init={path}"
            )
        if dcp and not self.recipe.trust_dcp and not _inside(path, self.out):
            raise ckpt.CheckpointError(
                f"checkpoint {path} is a DCP checkpoint outside out={self.out}; its metadata is "
                "pickled (loading can run code), so it is resumed only inside the run's own out: "
                "pass train.trust_dcp=true if you trust it, or start from its weights with "
                f"train.init={path}"
            )
        if dcp:
            loaded = self._load_dcp(path)
        else:
            loaded = ckpt.load_checkpoint(path, self.params, self.optimizer)
        was = (loaded.state.get("distributed") or {}).get("world", 1)
        if self.rank and not ckpt.load_rank_rng(path, self.rank):
            self.notice(f"checkpoint {path} holds no RNG states of rank {self.rank}")
        if was != self.world:
            self.notice(
                f"checkpoint {path} was written by {was} process(es), this run has {self.world}: "
                "the batches are the same, the per-rank RNG streams (dropout) are not"
            )
        return loaded

    # ---- FSDP state --------------------------------------------------------------------------
    def _full_state(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """(model, optimiser) sharded state dicts of what trains (``get_state_dict``)."""
        from torch.distributed.checkpoint.state_dict import StateDictOptions, get_state_dict

        opts = StateDictOptions(ignore_frozen_params=True)
        return get_state_dict(self.root, self.optimizer, options=opts)

    def _dcp_state(
        self, full: tuple[dict[str, Any], dict[str, Any]] | None = None
    ) -> dict[str, Any]:
        """What DCP writes: the sharded state of what trains, except that a ``new_token_rows``
        matrix (and its AdamW moments) is only its trained rows, gathered ``[rows, d]`` under
        ``rows`` (the rest of the matrix never changes: its gradient is masked), so a paper-size
        checkpoint holds the added tokens' rows, not the 128k-row embeddings and heads."""
        model, optim = full if full is not None else self._full_state()
        cut = {self._fqn[tp.name]: tp for tp in self.params if tp.rows is not None}
        rows: dict[str, torch.Tensor] = {}
        kept_model = {k: v for k, v in model.items() if k not in cut}
        for fqn, tp in cut.items():
            rows[f"model.{fqn}"] = self._gather_rows(tp, model[fqn])
        state = {}
        for fqn, st in optim.get("state", {}).items():
            if fqn not in cut:
                state[fqn] = st
                continue
            shape = tuple(cut[fqn].param.shape)
            state[fqn] = {}
            for k, v in st.items():
                if isinstance(v, torch.Tensor) and tuple(v.shape) == shape:
                    rows[f"optim.{fqn}.{k}"] = self._gather_rows(cut[fqn], v)
                else:
                    state[fqn][k] = v
        kept_optim = {**optim, "state": state}
        return {"model": kept_model, "optim": kept_optim, "rows": rows}

    def _local_span(
        self, tp: TrainParam, t: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(local shard of ``t``, positions of ``tp.rows`` held here, their local indices).
        FSDP2 shards dim 0 in ``torch.chunk`` pieces; DDP and one process hold it whole."""
        local = t.to_local() if hasattr(t, "to_local") else t
        rows = tp.rows.to(local.device)
        if local.shape[0] == t.shape[0]:
            return local, torch.ones_like(rows, dtype=torch.bool), rows
        chunk = math.ceil(t.shape[0] / self.world)
        start = chunk * self.rank
        here = (rows >= start) & (rows < start + local.shape[0])
        return local, here, rows[here] - start

    def _gather_rows(self, tp: TrainParam, t: torch.Tensor) -> torch.Tensor:
        """The ``tp.rows`` of dim-0-sharded ``t``, whole ``[rows, ...]`` on every rank (each row
        lives on one rank: an all-reduce of zeros elsewhere)."""
        local, here, idx = self._local_span(tp, t)
        out = torch.zeros((len(tp.rows), *local.shape[1:]), dtype=local.dtype, device=local.device)
        out[here] = local[idx].detach()
        if local.shape[0] != t.shape[0]:
            dist.all_reduce(out)
        return out

    def _scatter_rows(self, tp: TrainParam, t: torch.Tensor, whole: torch.Tensor) -> None:
        """Write ``whole`` (``[rows, ...]``) into the ``tp.rows`` of ``t``'s local shard."""
        local, here, idx = self._local_span(tp, t)
        with torch.no_grad():
            local[idx] = whole.to(local.device, local.dtype)[here]

    def _load_dcp(self, path: Path) -> ckpt.Loaded:
        import json

        import torch.distributed.checkpoint as dcp
        from safetensors.torch import load_file
        from torch.distributed.checkpoint.state_dict import StateDictOptions, set_state_dict

        model, optim = self._full_state()
        state = self._dcp_state((model, optim))  # the same tensors, the rows cut out
        if not (path / ckpt.DCP / ".metadata").is_file():
            raise ckpt.CheckpointError(f"checkpoint {path}: {ckpt.DCP}/.metadata is missing")
        dcp.load(state, checkpoint_id=str(path / ckpt.DCP))
        keys = set_state_dict(  # the rows matrices get their current values, then their rows
            self.root,
            self.optimizer,
            model_state_dict=model,
            optim_state_dict=optim,
            options=StateDictOptions(ignore_frozen_params=True, strict=False),
        )
        for tp in self.params:
            if tp.rows is None:
                continue
            fqn = self._fqn[tp.name]
            self._scatter_rows(tp, tp.param, state["rows"][f"model.{fqn}"])
            opt_state = self.optimizer.state.get(tp.param, {})
            for k, v in opt_state.items():
                key = f"optim.{fqn}.{k}"
                if key in state["rows"]:
                    self._scatter_rows(tp, v, state["rows"][key])
        trained = set(self._fqn.values())
        missing = sorted(k for k in keys.missing_keys if k in trained)
        if missing or keys.unexpected_keys:
            raise ckpt.CheckpointError(
                f"checkpoint {path} holds other trainable parameters than this run: not in it "
                f"{missing[:5]}, not trained now {sorted(keys.unexpected_keys)[:5]}; resume with "
                "the experiment and recipe that wrote it"
            )
        doc = json.loads((path / ckpt.STATE).read_text())
        ckpt.set_rng_state(load_file(str(path / ckpt.RNG)), doc["rng"])
        return ckpt.Loaded(path, int(doc["step"]), doc)

    def _full_weights(self) -> dict[str, torch.Tensor]:
        """The trained weights by ``TrainParam.name``, whole, on rank 0 (collective)."""
        from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict

        opts = StateDictOptions(full_state_dict=True, cpu_offload=True, ignore_frozen_params=True)
        full = get_model_state_dict(self.root, options=opts)
        if not self.is_main:
            return {}
        out = {}
        for tp in self.params:
            t = full[self._fqn[tp.name]]
            out[tp.name] = t[tp.rows] if tp.rows is not None else t
        return out

    def _mask_rows(self) -> None:
        """Zero the gradient of the frozen rows of ``new_token_rows`` matrices (FSDP: their
        gradient hooks stayed on the parameters ``fully_shard`` replaced). Dim 0 is sharded in
        ``torch.chunk`` pieces."""
        for tp in self.params:
            g = tp.param.grad
            if tp.rows is None or g is None:
                continue
            local, _, idx = self._local_span(tp, g)
            keep = torch.zeros(local.shape[0], dtype=torch.bool, device=local.device)
            keep[idx] = True
            local[~keep] = 0

    @contextlib.contextmanager
    def _whole(self) -> Iterator[None]:
        """Every FSDP unit gathered (the same collectives on every rank), resharded after."""
        if self.strategy != "fsdp":
            yield
            return
        units = [*self._layers, self.root]
        for m in units:
            m.unshard()
        try:
            yield
        finally:
            for m in units:
                m.reshard()

    @contextlib.contextmanager
    def _micro_batch(self, last: bool) -> Iterator[None]:
        """One micro-batch's forward and backward: the gradients are reduced after the last."""
        if self.strategy == "ddp":
            with contextlib.nullcontext() if last else self.engine.no_sync():
                yield
            return
        self.root.set_requires_gradient_sync(last)
        self.root.set_reshard_after_backward(last)
        for layer in self._layers:  # the joint layer never calls a layer's forward (see above)
            layer.unshard()
        yield

    # ---- steps ------------------------------------------------------------------------------
    def train_step(self, step: int) -> dict[str, Any]:
        """Optimiser step ``step`` over the global batch (this rank's share); global metrics."""
        import time

        r = self.recipe
        t0 = time.perf_counter()
        lr = r.schedule.lr_at(step)
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        self._set_mode(True)
        batch = self.sampler.global_batch(step - 1)
        scale = self.world / max(sum(self.data.refs[i].targets for i in batch), 1)
        mbs = rank_micro_batches(self.data.refs, batch, r.micro_batch_size, self.rank, self.world)
        sums = LossSums()
        for j, items in enumerate(mbs):
            with self._micro_batch(j == len(mbs) - 1):
                loss, parts = self.engine(self.data, items)
                (loss * scale).backward()
            sums.add(parts)
        if self.strategy == "fsdp":
            self._mask_rows()
        return self._finish_step(step, lr, t0, sums)

    def _reduce(self, sums: LossSums) -> LossSums:
        return gather_sums(sums, self.world)

    def validate(self) -> dict[str, float]:
        """``val/loss`` over the validation episodes, each rank its share, summed."""
        if self.val is None:
            return {}
        self._set_mode(False)
        sums = LossSums()
        mine = list(range(len(self.val)))[self.rank :: self.world]
        with torch.no_grad(), self._whole():
            for items in micro_batches(self.val.refs, mine, self.recipe.micro_batch_size):
                _, parts = self._forward(self.val, items)  # no collectives inside
                sums.add(parts)
        self._set_mode(True)
        return self._reduce(sums).metrics("val/")

    def save(self, step: int) -> Path:
        """Checkpoint ``step``: rank 0's files as one process writes them (DDP) or DCP plus the
        gathered weights (FSDP), each rank's RNG states; renamed into place by rank 0."""
        epoch, offset = self.sampler.position(step)
        root = self.out / ckpt.CHECKPOINTS
        tmp = root / f"{step}.tmp"
        if self.is_main:
            tmp = ckpt.begin_checkpoint(self.out, step)
        self._barrier()
        rng_doc = ckpt.write_rng(tmp, self.rank)
        doc: dict[str, Any] = {
            "data": {"epoch": epoch, "offset": offset, "fingerprint": self._data_fingerprint()},
            "schedule": {"step": step, "lr": self.recipe.schedule.lr_at(step)},
            "metrics": self.history[-1] if self.history else {},
            "distributed": {"strategy": self.strategy, "world": self.world},
            "step": int(step),
            "rng": rng_doc,
            "rows": {tp.name: tp.rows.tolist() for tp in self.params if tp.rows is not None},
        }
        if self.init_step is not None:
            doc["init_step"] = self.init_step
        if self.strategy == "ddp":
            if self.is_main:
                ckpt.write_weights(tmp, {tp.name: tp.value() for tp in self.params})
                tensors, doc["optimizer"] = ckpt.optimizer_state(self.optimizer, self.params)
                save_file(tensors, str(tmp / ckpt.OPTIMIZER))
        else:
            import torch.distributed.checkpoint as dcp

            weights = self._full_weights()
            dcp.save(self._dcp_state(), checkpoint_id=str(tmp / ckpt.DCP))
            doc["optimizer"] = {"dcp": ckpt.DCP}
            if self.is_main:
                ckpt.write_weights(tmp, weights)
        self._barrier()
        final = root / str(step)
        if self.is_main:
            final = ckpt.finish_checkpoint(
                self.out, step, tmp, doc, self.config_text, self.recipe.keep
            )
        self._barrier()
        return final


def _check_unit_dtypes(where: str, module: nn.Module) -> None:
    dtypes = {p.dtype for p in module.parameters() if p.requires_grad}
    if len(dtypes) > 1:
        raise DistributedError(
            f"FSDP unit {where} trains parameters of several dtypes "
            f"({', '.join(sorted(str(d) for d in dtypes))}); FSDP2 needs one dtype per unit: keep "
            "the trained parts in one dtype (size.dtype), or use train.strategy=ddp"
        )


def _inside(path: Path, out: Path) -> bool:
    try:
        Path(path).resolve().relative_to(Path(out).resolve())
        return True
    except ValueError:
        return False


__all__ = [
    "DistEnv",
    "DistributedError",
    "DistributedTrainer",
    "TrainModule",
    "broadcast",
    "device_type",
    "gather_sums",
    "process_group",
    "strategy_of",
]
