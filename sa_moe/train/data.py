"""Training data: datasets -> indexed episodes -> length-bucketed batches in a restorable order.

``EpisodeSet`` reads LeRobot datasets (ours: ``sa_moe.data.lerobot``) for one system: every
episode is cut at load time with ``training_example`` (through the dataset's ``TokenCache``, built
beside it on first use, when ``cache=True``), measured once (its rows and targets under the
layout of its mode) and kept converted in a small LRU. Episodes of ``mode=speech_only`` are cut
and built with that mode's layout (``system.layout_for``): one model, one vocabulary.

``BatchSampler`` is a pure function of ``(seed, epoch)`` and the index (no loader state to save):

1. the epoch's slots: each task gets ``round(N * w_t / sum(w))`` slots of the ``N`` episodes
   (largest remainder), filled by cycling through its episodes in a shuffled order; without
   weights (or with weights equal to the counts, as generated data has) every episode once;
2. the slots shuffled, cut to a whole number of batches (the rest is dropped for that epoch);
3. length bucketing: each run of ``bucket_batches`` batches is sorted by (mode, rows) and cut
   into batches, whose order within the run is shuffled again;
4. step ``s`` (0-based) is batch ``s % steps_per_epoch`` of epoch ``s // steps_per_epoch``; rank
   ``r`` of ``world`` takes items ``r, r + world, ...`` of it (the global batch is the same for
   any number of ranks).

So the data position of a run is its step: a resumed run reads the batches the uninterrupted
run would have read. ``micro_batches`` splits a batch into forwards of one mode each;
``rank_micro_batches`` splits a rank's share so that every rank runs as many forwards.
"""

from __future__ import annotations

import random
from collections import OrderedDict
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from sa_moe.data.timeline import TrainingExample, training_example
from sa_moe.errors import SaMoeError
from sa_moe.modality.base import fingerprint

if TYPE_CHECKING:
    from sa_moe.build import System


class TrainDataError(SaMoeError, ValueError):
    """Training data that cannot make the batches asked for (names the data and the way out)."""


@dataclass(frozen=True)
class EpisodeRef:
    """One indexed episode: dataset number and episode index in it, task, mode, its sequence
    rows (after history windows) and targets (label positions)."""

    dataset: int
    index: int
    task: str
    mode: str
    rows: int
    targets: int


@contextmanager
def kept_rng() -> Iterator[None]:
    """Run a block without touching python's, numpy's or torch's global RNG state."""
    py, npy, cpu = random.getstate(), np.random.get_state(), torch.get_rng_state()
    try:
        yield
    finally:
        random.setstate(py)
        np.random.set_state(npy)
        torch.set_rng_state(cpu)


def training_builder(system: System, mode: str | None = None, history: str = "mask") -> Any:
    """The ``SequenceBuilder`` training uses. ``history="mask"`` (``train.history``, the default):
    every row kept, each block's history windows in its attention mask (``mask_history``), so one
    forward trains every block exactly as the incremental session sees it; ``"drop"``: the rows
    outside the last block's windows are dropped (shorter, but only the last blocks' images and
    actions are in the sequence)."""
    return system.sequence_builder(mode=mode, mask_history=history == "mask")


class EpisodeSet:
    """The episodes of ``roots`` (LeRobot dataset directories) for ``system``.

    tasks: keep only these tasks (None: all); cache: read through each dataset's ``TokenCache``
    (built beside it on first use; a dataset that is not writable is read without one);
    keep: converted examples held in memory; build_cache: build a missing cache (False: open
    what another process built, or read without one). ``refs`` is the index; ``example(i)`` the
    ``TrainingExample`` of ``refs[i]``.
    """

    def __init__(
        self,
        roots: Sequence[str | Path],
        system: System,
        *,
        tasks: Sequence[str] | None = None,
        cache: bool = True,
        keep: int = 256,
        notice: Any = None,
        build_cache: bool = True,
        history: str = "mask",
    ) -> None:
        from sa_moe.data.lerobot import LeRobotDataset

        self.history = history
        self.system = system
        self.roots = [Path(r) for r in roots]
        self.keep = max(1, int(keep))
        self._notice = notice or (lambda msg: None)
        self._build_cache = bool(build_cache)
        self.datasets = [LeRobotDataset(r) for r in self.roots]  # a bad path fails here, early
        self.caches: list[Any] = []
        for root in self.roots:
            self.caches.append(self._open_cache(root) if cache else None)
        self._examples: OrderedDict[int, TrainingExample] = OrderedDict()
        self._fingerprint: list[dict[str, Any]] | None = None
        self.dropped: dict[str, int] = {}
        self.refs: list[EpisodeRef] = []
        wanted = None if tasks is None else set(tasks)
        for d, ds in enumerate(self.datasets):
            for row in ds.episodes_table():
                task = str(row["meta"].get("task") or "demonstration")
                if wanted is not None and task not in wanted:
                    self.dropped[task] = self.dropped.get(task, 0) + 1
                    continue
                self._index(d, int(row["episode_index"]), task)
        if not self.refs:
            raise TrainDataError(
                f"no episodes to train on in {[str(r) for r in self.roots]}"
                + (
                    f" for tasks {sorted(wanted)} (they hold {sorted(self.dropped)})"
                    if wanted
                    else ""
                )
                + "; pass datasets of those tasks, or train.tasks=null to use every episode"
            )

    def _open_cache(self, root: Path) -> Any:
        from sa_moe.data.cache import TokenCacheError, dataset_cache

        try:
            with kept_rng():
                return dataset_cache(root, self.system, build=self._build_cache)
        except OSError as exc:  # a read-only dataset: no cache, same examples
            self._notice(f"no token cache for {root} ({exc}); episodes are tokenized at load")
            return None
        except TokenCacheError as exc:  # not built by the process that builds it
            if self._build_cache:
                raise
            self._notice(f"no token cache for {root} ({exc}); episodes are tokenized at load")
            return None

    def _convert(self, dataset: int, index: int) -> TrainingExample:
        ep = self.datasets[dataset].episode(index)
        cache = self.caches[dataset]
        with kept_rng():  # conversion never moves the training RNG (exact resume)
            return training_example(
                ep, self.system, cache=cache, key=index if cache is not None else None
            )

    def _index(self, dataset: int, index: int, task: str) -> None:
        ex = self._convert(dataset, index)
        mode = str(ex.meta["mode"])
        # the counts only: with history=mask they are those of the whole stream (no [T, T] mask)
        keep_all = self.history == "mask"
        builder = self.system.sequence_builder(mode=mode, apply_history=not keep_all)
        batch = builder.build(ex.timeline)
        rows = int(batch.attention_mask.sum())
        targets = int((batch.labels != -100).sum())
        self.refs.append(EpisodeRef(dataset, index, task, mode, rows, targets))
        self._remember(len(self.refs) - 1, ex)

    def _remember(self, i: int, ex: TrainingExample) -> None:
        self._examples[i] = ex
        self._examples.move_to_end(i)
        while len(self._examples) > self.keep:
            self._examples.popitem(last=False)

    def __len__(self) -> int:
        return len(self.refs)

    def select(self, keep: Sequence[int]) -> None:
        """Keep only ``refs[i]`` for ``i`` in ``keep`` (in that order); the datasets and their
        fingerprint stay (a resumed run selects the same way)."""
        self.refs = [self.refs[i] for i in keep]
        self._examples.clear()

    def example(self, i: int) -> TrainingExample:
        """The ``TrainingExample`` of ``refs[i]`` (converted again when it left the LRU)."""
        if i in self._examples:
            self._examples.move_to_end(i)
            return self._examples[i]
        ref = self.refs[i]
        ex = self._convert(ref.dataset, ref.index)
        self._remember(i, ex)
        return ex

    def task_counts(self) -> dict[str, int]:
        """Episodes per task, in first-seen order."""
        out: dict[str, int] = {}
        for r in self.refs:
            out[r.task] = out.get(r.task, 0) + 1
        return out

    def fingerprint(self) -> list[dict[str, Any]]:
        """Per dataset: its path, episode count and a digest of its episodes table (the meta of
        every episode): a resumed run refuses data that changed under the same path."""
        if self._fingerprint is None:
            self._fingerprint = []
            for root, ds in zip(self.roots, self.datasets, strict=True):
                metas = [row["meta"] for row in ds.episodes_table()]
                self._fingerprint.append(
                    {"path": str(root), "episodes": ds.num_episodes, "digest": fingerprint(metas)}
                )
        return self._fingerprint


def _largest_remainder(total: int, weights: Mapping[str, float]) -> dict[str, int]:
    s = sum(weights.values())
    raw = {k: total * w / s for k, w in weights.items()}
    out = {k: int(v) for k, v in raw.items()}
    order = sorted(raw, key=lambda k: (out[k] - raw[k], list(raw).index(k)))
    for k in order[: total - sum(out.values())]:
        out[k] += 1
    return out


class BatchSampler:
    """Batches of ``batch_size`` ref indices per step, a pure function of (seed, epoch, step).

    weights: task -> mixture weight (None: every episode once per epoch); tasks of the data
    without a weight are not sampled.
    """

    def __init__(
        self,
        refs: Sequence[EpisodeRef],
        batch_size: int,
        *,
        seed: int = 0,
        weights: Mapping[str, float] | None = None,
        bucket_batches: int = 8,
        rank: int = 0,
        world: int = 1,
    ) -> None:
        self.refs = list(refs)
        self.batch_size = int(batch_size)
        self.seed = int(seed)
        self.bucket_batches = max(1, int(bucket_batches))
        self.rank, self.world = int(rank), int(world)
        by_task: dict[str, list[int]] = {}
        for i, r in enumerate(self.refs):
            by_task.setdefault(r.task, []).append(i)
        self.by_task = by_task
        if weights is None:
            self.slots = {t: len(v) for t, v in by_task.items()}
        else:
            weights = {t: float(w) for t, w in weights.items() if t in by_task}
            self.slots = _largest_remainder(sum(len(by_task[t]) for t in weights), weights)
        n = sum(self.slots.values())
        self.steps_per_epoch = n // self.batch_size
        if self.steps_per_epoch < 1:
            raise TrainDataError(
                f"train.batch_size={self.batch_size} is more than the {n} episodes an epoch holds "
                f"({dict(self.slots)}); lower train.batch_size or give more episodes "
                "(train.episodes, or more data)"
            )
        if self.batch_size % self.world:
            raise TrainDataError(
                f"train.batch_size={self.batch_size} does not split over {self.world} ranks; "
                f"choose a multiple of {self.world} (e.g. train.batch_size="
                f"{self.batch_size + self.world - self.batch_size % self.world}) or another "
                "number of processes"
            )
        self._epochs: OrderedDict[int, list[list[int]]] = OrderedDict()

    def epoch(self, epoch: int) -> list[list[int]]:
        """The batches (global: every rank's items) of ``epoch``."""
        if epoch in self._epochs:
            return self._epochs[epoch]
        rng = np.random.default_rng([self.seed, int(epoch)])
        slots: list[int] = []
        for task, n in self.slots.items():
            members = self.by_task[task]
            filled: list[int] = []
            while len(filled) < n:
                filled += [members[j] for j in rng.permutation(len(members))]
            slots += filled[:n]
        order = [slots[j] for j in rng.permutation(len(slots))]
        order = order[: self.steps_per_epoch * self.batch_size]
        run = self.batch_size * self.bucket_batches
        batches: list[list[int]] = []
        for start in range(0, len(order), run):
            chunk = sorted(
                order[start : start + run],
                key=lambda i: (self.refs[i].mode, self.refs[i].rows, self.refs[i].index),
            )
            group = [chunk[k : k + self.batch_size] for k in range(0, len(chunk), self.batch_size)]
            batches += [group[j] for j in rng.permutation(len(group))]
        self._epochs[epoch] = batches
        while len(self._epochs) > 2:
            self._epochs.popitem(last=False)
        return batches

    def position(self, step: int) -> tuple[int, int]:
        """(epoch, batch offset in it) of 0-based ``step``."""
        return divmod(int(step), self.steps_per_epoch)

    def global_batch(self, step: int) -> list[int]:
        """The ref indices of 0-based ``step``, every rank's."""
        epoch, offset = self.position(step)
        return self.epoch(epoch)[offset]

    def batch(self, step: int) -> list[int]:
        """The ref indices of 0-based ``step`` that are this rank's."""
        return self.global_batch(step)[self.rank :: self.world]


def micro_batches(refs: Sequence[EpisodeRef], batch: Sequence[int], size: int) -> list[list[int]]:
    """``batch`` split into forwards of at most ``size`` episodes, each of one mode, longest
    first within a mode (so padding stays small)."""
    by_mode: dict[str, list[int]] = {}
    for i in batch:
        by_mode.setdefault(refs[i].mode, []).append(i)
    out = []
    for mode in sorted(by_mode):
        items = sorted(by_mode[mode], key=lambda i: (-refs[i].rows, i))
        out += [items[k : k + size] for k in range(0, len(items), size)]
    return out


def rank_micro_batches(
    refs: Sequence[EpisodeRef], batch: Sequence[int], size: int, rank: int, world: int
) -> list[list[int]]:
    """Rank ``rank``'s share of the global ``batch`` (items ``rank, rank + world, ...``) as
    ``micro_batches``, its largest ones halved until it has as many as the rank with the most.

    Every rank then runs the same number of forwards and backwards, so their collectives pair up
    (a rank whose share mixes modes needs more forwards). Always possible: a rank's share has
    ``len(batch) / world`` items and a micro-batch at least one.
    """
    mine = micro_batches(refs, batch[rank::world], size)
    most = max(len(micro_batches(refs, batch[r::world], size)) for r in range(world))
    while len(mine) < most:
        k = max(range(len(mine)), key=lambda j: (len(mine[j]), -j))
        if len(mine[k]) < 2:  # shares of unequal size (a batch that does not split evenly)
            break
        half = (len(mine[k]) + 1) // 2
        mine[k : k + 1] = [mine[k][:half], mine[k][half:]]
    return mine


def generate_dataset(
    out: Path,
    tasks: Mapping[str, float],
    episodes: int,
    split: str,
    *,
    env: str | None,
    image_size: int = 64,
    workers: int | str = "auto",
    progress: bool = False,
) -> Path:
    """Generate (or resume generating) ``episodes`` of the mixture ``tasks`` into ``out``."""
    from sa_moe.data.generate import generate, make_plan

    plan = make_plan(dict(tasks), split, int(episodes), env=env, image_size=int(image_size))
    with kept_rng():
        return generate(out, plan, workers=workers, progress=progress)


__all__ = [
    "BatchSampler",
    "EpisodeRef",
    "EpisodeSet",
    "TrainDataError",
    "generate_dataset",
    "kept_rng",
    "micro_batches",
    "rank_micro_batches",
]
