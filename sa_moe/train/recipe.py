"""The ``train`` config node read once into a checked ``Recipe``, and the closed-form schedule.

``cfg.train`` is the run settings of ``config.yaml`` (data, checkpoints, logging) with a recipe
(``train/{tiny,stage1,stage2,stage3}.yaml``: kinds that train, tasks, optimiser, batch) merged over
them. ``Recipe.from_config`` checks every key before anything is built: an unknown key, a kind
outside ``sa_moe.model.lora.KINDS``, a batch that micro-batches do not divide or a
``train.keep`` below 2 is a ``TrainConfigError`` naming the key, the value and the way out. Keys a
recipe leaves out take the defaults of ``DEFAULTS`` (so a new recipe lists only what it changes).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from sa_moe.errors import SaMoeError
from sa_moe.model.lora import KINDS, UnknownKindError, check_kinds

PRECISIONS = ("fp32", "bf16")
#: train.strategy under torchrun (several processes); one process always runs alone
STRATEGIES = ("auto", "ddp", "fsdp")
DECAYS = ("constant", "linear")
#: config keys that may change when a run resumes (everything else must match)
RESUMABLE_CHANGES = (
    "out",
    "run.out_dir",
    "checkpoint",  # what `sa-moe run` loads; a training run reads train.init
    "train.trust_dcp",
    "train.max_steps",
    "train.log_every",
    "train.save_every",
    "train.keep",
    "train.progress",
    "train.resume",
    "train.threads",
    "train.val_every",
    "train.strategy",
    "train.tensorboard",
)
#: every key of ``cfg.train`` with its default (a recipe that leaves one out gets this)
DEFAULTS: dict[str, Any] = {
    # run settings (config.yaml)
    "data": [],
    "val_data": [],
    "episodes": 8,
    "val_episodes": 4,
    "cache": "auto",
    "init": None,
    "resume": "auto",
    "log_every": 1,
    "save_every": 100,
    "keep": 2,
    "val_every": 50,
    "progress": True,
    "device": "auto",
    "threads": "auto",
    "strategy": "auto",
    "trust_dcp": False,
    "tensorboard": False,
    # the recipe (train/*.yaml)
    "stage": None,
    "expert": None,
    "mel_weight": 1.0,
    "trainable": [],
    "frozen": [],
    "tasks": None,
    "optimizer": {
        "name": "adamw",
        "lr": 1.0e-3,
        "betas": [0.9, 0.95],
        "eps": 1.0e-8,
        "weight_decay": 0.0,
    },
    "schedule": {
        "name": "linear_warmup",
        "warmup_fraction": 0.01,
        "decay": "constant",
        "min_lr_ratio": 0.0,
    },
    "batch_size": 1,
    "micro_batch_size": None,
    "max_steps": 1,
    "max_grad_norm": 1.0,
    "precision": "fp32",
    "bucket_batches": 8,
    "history": "mask",
}


#: ``train.expert`` -> the single-expert experiment stage 1 builds for it, and its default tasks
ALONE: dict[str, tuple[str, dict[str, float]]] = {
    "speech": ("speech_alone", {"asr": 1.0, "spoken_qa": 1.0}),
    "action": ("action_alone", {"speech_manipulation": 1.0}),
}


class TrainConfigError(SaMoeError, ValueError):
    """A ``train.*`` setting that cannot work (names the key, the value and the way out)."""


def _hint(word: str, options: Sequence[str]) -> str:
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


@dataclass(frozen=True)
class Schedule:
    """Linear warm-up over ``warmup_fraction`` of ``max_steps``, then ``constant`` or ``linear``
    decay to ``min_lr_ratio * lr`` at ``max_steps``. A closed form of the step: a resumed run
    gets the learning rate the uninterrupted run had (``lr_at``)."""

    lr: float
    max_steps: int
    warmup_fraction: float = 0.01
    decay: str = "constant"
    min_lr_ratio: float = 0.0

    @property
    def warmup_steps(self) -> int:
        """``ceil(warmup_fraction * max_steps)``, at least 1."""
        return max(1, math.ceil(self.warmup_fraction * self.max_steps - 1e-9))

    def lr_at(self, step: int) -> float:
        """The learning rate of optimiser step ``step`` (1-based)."""
        w = self.warmup_steps
        if step <= w:
            return self.lr * step / w
        if self.decay == "constant" or self.max_steps <= w:
            return self.lr
        frac = min(1.0, (step - w) / (self.max_steps - w))
        return self.lr * (1.0 - (1.0 - self.min_lr_ratio) * frac)


@dataclass(frozen=True)
class Recipe:
    """``cfg.train`` checked: what trains, on what, how, and where the run keeps its state.

    trainable / frozen: kinds (``sa_moe.model.lora.KINDS``); a kind in neither list is frozen.
    tasks: task -> mixture weight, or None (the data's own mixture). data / val_data: dataset
    directories (empty: generated into ``out/data`` / ``out/data_val``).
    """

    trainable: tuple[str, ...]
    frozen: tuple[str, ...]
    tasks: dict[str, float] | None
    schedule: Schedule
    betas: tuple[float, float]
    eps: float
    weight_decay: float
    batch_size: int
    micro_batch_size: int
    max_steps: int
    max_grad_norm: float | None
    precision: str
    bucket_batches: int
    data: tuple[str, ...]
    val_data: tuple[str, ...]
    episodes: int
    val_episodes: int
    cache: str
    init: str | None
    resume: str
    log_every: int
    save_every: int
    keep: int
    val_every: int
    progress: bool
    device: str
    threads: int | str
    strategy: str = "auto"
    trust_dcp: bool = False
    history: str = "mask"
    stage: int | None = None
    expert: str | None = None
    mel_weight: float = 1.0
    tensorboard: bool = False
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def lr(self) -> float:
        """The peak learning rate."""
        return self.schedule.lr

    @property
    def accumulation(self) -> int:
        """Micro-batches of ``micro_batch_size`` per optimiser step (one mode each adds more)."""
        return self.batch_size // self.micro_batch_size

    @classmethod
    def from_config(cls, train: DictConfig | Mapping[str, Any] | None) -> Recipe:
        """Check ``cfg.train`` (every key, before anything is built)."""
        given = _plain(train) or {}
        if not isinstance(given, dict):
            raise TrainConfigError(f"train={given!r} must be a mapping (a train/*.yaml recipe)")
        unknown = sorted(set(given) - set(DEFAULTS))
        if unknown:
            hints = "".join(_hint(k, list(DEFAULTS)) for k in unknown)
            raise TrainConfigError(
                f"unknown train key(s) {unknown}{hints}; the train keys are "
                f"{', '.join(DEFAULTS)} (docs/training.md)"
            )
        t = {**DEFAULTS, **given}
        for key in ("optimizer", "schedule"):
            node = t[key] or {}
            if not isinstance(node, dict):
                raise TrainConfigError(f"train.{key}={node!r} must be a mapping")
            bad = sorted(set(node) - set(DEFAULTS[key]))
            if bad:
                hints = "".join(_hint(k, list(DEFAULTS[key])) for k in bad)
                raise TrainConfigError(
                    f"unknown train.{key} key(s) {bad}{hints}; train.{key} has "
                    f"{', '.join(DEFAULTS[key])}"
                )
            t[key] = {**DEFAULTS[key], **node}
        opt, sch = t["optimizer"], t["schedule"]
        if str(opt["name"]).lower() != "adamw":
            raise TrainConfigError(
                f"train.optimizer.name={opt['name']!r}; the trainer runs AdamW "
                "(train.optimizer.name=adamw)"
            )
        if str(sch["name"]) != "linear_warmup":
            raise TrainConfigError(
                f"train.schedule.name={sch['name']!r}; the schedule is linear_warmup (then "
                "train.schedule.decay=constant|linear)"
            )
        if sch["decay"] not in DECAYS:
            raise TrainConfigError(
                f"train.schedule.decay={sch['decay']!r}; choose one of {', '.join(DECAYS)}"
            )
        trainable = _kinds(t["trainable"], "train.trainable")
        frozen = _kinds(t["frozen"], "train.frozen")
        both = sorted(set(trainable) & set(frozen))
        if both:
            raise TrainConfigError(
                f"kind(s) {both} are in both train.trainable and train.frozen; list each kind "
                "in one of them (a kind in neither is frozen)"
            )
        if not trainable:
            raise TrainConfigError(
                f"train.trainable is empty: nothing would train; name kinds from {', '.join(KINDS)}"
            )
        batch = _int(t, "batch_size", 1)
        micro = batch if t["micro_batch_size"] is None else _int(t, "micro_batch_size", 1)
        if micro > batch or batch % micro:
            raise TrainConfigError(
                f"train.micro_batch_size={micro} must divide train.batch_size={batch}; "
                f"e.g. train.micro_batch_size={math.gcd(batch, micro)}"
            )
        keep = _int(t, "keep", 1)
        if keep < 2:
            raise TrainConfigError(
                f"train.keep={keep}: keep at least 2 checkpoints, so a corrupt last one still "
                "leaves one to resume from"
            )
        precision = str(t["precision"])
        if precision not in PRECISIONS:
            raise TrainConfigError(
                f"train.precision={precision!r}; choose one of {', '.join(PRECISIONS)} (bf16 "
                "autocasts on CUDA and runs fp32 on CPU)"
            )
        betas = tuple(float(b) for b in (opt["betas"] or ()))
        if len(betas) != 2 or not all(0.0 <= b < 1.0 for b in betas):
            raise TrainConfigError(
                f"train.optimizer.betas={list(betas)} must be two numbers in [0, 1), e.g. [0.9, 0.95]"
            )
        lr = _float(opt, "lr", "train.optimizer.lr")
        if not lr > 0:
            raise TrainConfigError(f"train.optimizer.lr={lr} must be > 0")
        wf = _float(sch, "warmup_fraction", "train.schedule.warmup_fraction")
        mr = _float(sch, "min_lr_ratio", "train.schedule.min_lr_ratio")
        if not (0.0 <= wf <= 1.0 and 0.0 <= mr <= 1.0):
            raise TrainConfigError(
                f"train.schedule.warmup_fraction={wf} and min_lr_ratio={mr} must lie in [0, 1]"
            )
        max_steps = _int(t, "max_steps", 1)
        clip = t["max_grad_norm"]
        clip = None if clip in (None, 0, 0.0) else _float(t, "max_grad_norm", "train.max_grad_norm")
        resume = str(t["resume"])
        cache = str(t["cache"])
        if cache not in ("auto", "none"):
            raise TrainConfigError(f"train.cache={cache!r}; choose auto or none")
        threads = t["threads"]
        if threads != "auto":
            threads = _int(t, "threads", 1)
        device = str(t["device"])
        if not (device in ("auto", "cpu") or device == "cuda" or device.startswith("cuda:")):
            raise TrainConfigError(f"train.device={device!r}; choose auto, cpu, cuda or cuda:N")
        strategy = str(t["strategy"])
        if strategy not in STRATEGIES:
            raise TrainConfigError(
                f"train.strategy={strategy!r}; choose one of {', '.join(STRATEGIES)} (auto: DDP "
                "under torchrun; docs/training.md)"
            )
        stage = None if t["stage"] is None else _int(t, "stage", 1)
        if stage is not None and stage > 3:
            raise TrainConfigError(f"train.stage={stage}; the stages are 1, 2 and 3")
        expert = t["expert"]
        if expert in ("", "none"):
            expert = None
        if expert is not None:
            expert = str(expert)
            if expert not in ALONE:
                raise TrainConfigError(
                    f"train.expert={expert!r}{_hint(expert, list(ALONE))}; stage 1 trains one "
                    f"expert alone: train.expert={'|'.join(ALONE)} (or leave it null)"
                )
            if stage != 1:
                raise TrainConfigError(
                    f"train.expert={expert} with train.stage={stage}: an expert trains alone in "
                    "stage 1 only; use train=stage1 (or small_stage1), or leave train.expert null"
                )
        mel_weight = _float(t, "mel_weight", "train.mel_weight")
        if not mel_weight >= 0:
            raise TrainConfigError(f"train.mel_weight={mel_weight} must be >= 0")
        return cls(
            trainable=tuple(trainable),
            frozen=tuple(frozen),
            tasks=_tasks(t["tasks"]),
            schedule=Schedule(lr, max_steps, wf, str(sch["decay"]), mr),
            betas=(betas[0], betas[1]),
            eps=_float(opt, "eps", "train.optimizer.eps"),
            weight_decay=_float(opt, "weight_decay", "train.optimizer.weight_decay"),
            batch_size=batch,
            micro_batch_size=micro,
            max_steps=max_steps,
            max_grad_norm=clip,
            precision=precision,
            bucket_batches=_int(t, "bucket_batches", 1),
            data=_paths(t["data"], "train.data"),
            val_data=_paths(t["val_data"], "train.val_data"),
            episodes=_int(t, "episodes", 1),
            val_episodes=_int(t, "val_episodes", 0),
            cache=cache,
            init=None if t["init"] in (None, "", "none") else str(t["init"]),
            resume=resume,
            log_every=_int(t, "log_every", 1),
            save_every=_int(t, "save_every", 1),
            keep=keep,
            val_every=_int(t, "val_every", 0),
            progress=bool(t["progress"]),
            device=device,
            threads=threads,
            strategy=strategy,
            trust_dcp=bool(t["trust_dcp"]),
            stage=stage,
            expert=expert,
            mel_weight=mel_weight,
            tensorboard=bool(t["tensorboard"]),
            history=_history(t["history"]),
            raw=t,
        )


#: ``train.history``: how a training batch applies the layout's history windows
HISTORIES = ("mask", "drop")


def _history(value: Any) -> str:
    """``mask``: every row kept, each block's windows in the attention mask (every block trained
    as the incremental session sees it); ``drop``: rows outside the last block's windows dropped
    (shorter sequences; only the last blocks' windowed segments are trained)."""
    h = str(value)
    if h not in HISTORIES:
        raise TrainConfigError(
            f"train.history={value!r}; choose train.history=mask (every block as deployed) or "
            "train.history=drop (shorter sequences, the last blocks' images and actions only)"
        )
    return h


def _plain(node: Any) -> Any:
    if isinstance(node, DictConfig | ListConfig):
        return OmegaConf.to_container(node, resolve=True)
    if isinstance(node, Mapping):
        return {k: _plain(v) for k, v in node.items()}
    return node


def _kinds(value: Any, key: str) -> list[str]:
    value = _plain(value) or []
    if isinstance(value, str):
        value = [value]
    try:
        return check_kinds(value, key)
    except UnknownKindError as exc:
        raise TrainConfigError(str(exc)) from None


def _int(t: Mapping[str, Any], key: str, lo: int) -> int:
    value = t[key]
    try:
        out = int(value)
        ok = float(value) == out and not isinstance(value, bool)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise TrainConfigError(f"train.{key}={value!r} is not an integer; pass e.g. train.{key}=2")
    if out < lo:
        raise TrainConfigError(f"train.{key}={out} must be >= {lo}")
    return out


def _float(t: Mapping[str, Any], key: str, where: str) -> float:
    try:
        return float(t[key])
    except (TypeError, ValueError):
        raise TrainConfigError(f"{where}={t[key]!r} is not a number") from None


def _paths(value: Any, key: str) -> tuple[str, ...]:
    value = _plain(value)
    if value is None:
        return ()
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list):
        raise TrainConfigError(
            f"{key}={value!r} must be a list of dataset directories: {key}=[DIR]"
        )
    return tuple(str(v) for v in value)


def _tasks(value: Any) -> dict[str, float] | None:
    """``train.tasks``: a mapping task -> weight (0 leaves a task out: a command-line dict merges
    into the recipe's), a list (equal weights), or None."""
    value = _plain(value)
    if value is None:
        return None
    if isinstance(value, str):
        value = [value]
    if isinstance(value, list):
        value = dict.fromkeys((str(v) for v in value), 1.0)
    if not isinstance(value, dict) or not value:
        raise TrainConfigError(
            f"train.tasks={value!r} must map task -> weight: 'train.tasks={{asr: 1.0, "
            "spoken_qa: 2.0}}' (or null: the data's own mixture)"
        )
    out = {}
    for k, w in value.items():
        try:
            w = float(w)
        except (TypeError, ValueError):
            w = float("nan")
        if not w >= 0:
            raise TrainConfigError(
                f"train.tasks: task {k!r} has weight {value[k]!r}; weights are >= 0 (0 leaves "
                "the task out)"
            )
        if w > 0:
            out[str(k)] = w
    if not out:
        raise TrainConfigError(f"train.tasks={value} leaves no task with a weight > 0; give one")
    return out


__all__ = [
    "ALONE",
    "DEFAULTS",
    "RESUMABLE_CHANGES",
    "STRATEGIES",
    "Recipe",
    "Schedule",
    "TrainConfigError",
]
