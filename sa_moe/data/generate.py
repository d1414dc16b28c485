"""Generate task episodes into a dataset: parallel, deterministic per seed, resumable.

A generation is a *plan* (the task mixture, its per-task episode counts, the split, the seed
offset, the env and image size) written first to ``meta/sa_moe/plan.json``. Episode ``i`` of the
plan is task ``tasks[i]`` with that task's ``j``-th seed of the split
(``splits.episode_seed(split, j, seed_offset)``), so its content does not depend on the number
of workers or on the order they finish in. Each worker writes one episode's files atomically and
its episode record last (``lerobot.write_episode``); a rerun of the same command skips the
episodes already written. Only when every episode is there does ``lerobot.finalize`` write the
tables and ``meta/info.json``: a killed generation never leaves a dataset that loads.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sa_moe.errors import SaMoeError
from sa_moe.tasks import splits

PLAN = "meta/sa_moe/plan.json"


class GenerateError(SaMoeError, ValueError):
    """A generation that cannot start or resume as asked."""


@dataclass
class Plan:
    """What a generation writes: ``tasks`` (name -> weight), ``counts`` (name -> episodes),
    ``order`` (episode index -> task name) and the settings every episode shares."""

    tasks: dict[str, float]
    counts: dict[str, int]
    split: str
    seed_offset: int
    env: str | None
    image_size: int
    params: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def order(self) -> list[str]:
        """Episode index -> task: the tasks interleaved by their share (deterministic)."""
        slots = []
        for name, n in self.counts.items():
            slots += [((k + 0.5) / n, name) for k in range(n)]
        return [
            name for _, name in sorted(slots, key=lambda s: (s[0], list(self.counts).index(s[1])))
        ]

    def assignments(self) -> list[tuple[int, str, int]]:
        """(episode index, task, seed) for every episode."""
        seen: dict[str, int] = {}
        out = []
        for i, name in enumerate(self.order):
            j = seen.get(name, 0)
            seen[name] = j + 1
            out.append((i, name, splits.episode_seed(self.split, j, self.seed_offset)))
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "tasks": self.tasks,
            "counts": self.counts,
            "split": self.split,
            "seed_offset": self.seed_offset,
            "env": self.env,
            "image_size": self.image_size,
            "params": self.params,
        }


def make_plan(
    tasks: Mapping[str, float],
    split: str,
    episodes: int,
    *,
    env: str | None = None,
    seed_offset: int = 0,
    image_size: int = 64,
    params: Mapping[str, Mapping[str, Any]] | None = None,
) -> Plan:
    """Split ``episodes`` over the mixture by largest remainder; check every name first."""
    from sa_moe.registry import get_plugin_manager

    splits.check_split(split, allow_unseen=True)
    if not tasks:
        raise GenerateError(
            "no task given: pass task=<name> or data.tasks={asr: 1.0, spoken_qa: 2.0}"
        )
    if episodes < 1:
        raise GenerateError(f"data.episodes must be >= 1, got {episodes}")
    registry = get_plugin_manager().registry("task")
    for name, w in tasks.items():
        registry.get(name)  # unknown names: the registry's error with "did you mean"
        if not float(w) > 0:
            raise GenerateError(f"task {name!r} has mixture weight {w}; weights must be > 0")
    params = {k: dict(v) for k, v in (params or {}).items()}
    stray = sorted(set(params) - set(tasks))
    if stray:
        raise GenerateError(f"data.params names task(s) {stray} that data.tasks lacks")
    total = sum(float(w) for w in tasks.values())
    raw = {n: episodes * float(w) / total for n, w in tasks.items()}
    counts = {n: int(r) for n, r in raw.items()}
    for n in sorted(raw, key=lambda n: (counts[n] - raw[n], list(raw).index(n)))[
        : episodes - sum(counts.values())
    ]:
        counts[n] += 1
    counts = {n: c for n, c in counts.items() if c > 0}
    splits.episode_seed(split, max(counts.values()) - 1, seed_offset)  # the range holds them
    return Plan(
        {n: float(w) for n, w in tasks.items()},
        counts,
        split,
        int(seed_offset),
        env,
        int(image_size),
        params,
    )


# --------------------------------------------------------------------------- workers
_TASKS: dict[tuple[str, str], Any] = {}


def _task(name: str, env: str | None, params: dict[str, Any]) -> Any:
    from sa_moe.tasks import make_task

    key = (name, json.dumps([env, params], sort_keys=True))
    if key not in _TASKS:
        from sa_moe.registry import lookup

        cls = lookup("tasks", name)
        use = env if (env is not None and env in getattr(cls, "envs", ())) else None
        _TASKS[key] = make_task(name, env=use, **params)
    return _TASKS[key]


def _generate_one(root: str, index: int, name: str, seed: int, plan: dict[str, Any]) -> int:
    """Worker: episode ``index`` (task ``name``, ``seed``) written into ``root``; returns frames."""
    from sa_moe.data import lerobot
    from sa_moe.plugins.envs.base import ensure_headless_gl

    ensure_headless_gl()
    task = _task(name, plan["env"], plan["params"].get(name, {}))
    ep = task.episode(seed, plan["split"], image_size=plan["image_size"])
    lerobot.write_episode(Path(root), index, ep)
    return ep.num_frames


def _check_env(plan: Plan) -> None:
    from sa_moe.registry import lookup

    if plan.env is None:
        return
    from sa_moe.tasks.manipulation import ADAPTER_ENVS

    for name in plan.counts:
        envs = getattr(lookup("tasks", name), "envs", ())
        if envs and plan.env in ADAPTER_ENVS:
            raise GenerateError(
                f"task {name!r}: env={plan.env} (the real benchmark's adapter) has no scripted "
                "demonstrator to record episodes with; generate on env=tabletop (LIBERO-like) or "
                "env=playtable (CALVIN-like), or import the benchmark's own demonstrations: "
                "sa-moe data import PATH out=DIR"
            )
        made = [e for e in envs if e not in ADAPTER_ENVS]  # where a demonstrator records it
        if envs and plan.env not in made:
            raise GenerateError(
                f"task {name!r} runs on {', '.join(made)}, not env={plan.env}; generate it with "
                f"env={made[0]} into another out"
            )


def generate(
    out: str | Path,
    plan: Plan,
    *,
    workers: int | str = "auto",
    progress: bool = True,
    manifest_extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``plan``'s episodes into ``out`` (resuming a generation of the same plan)."""
    from sa_moe.data import lerobot

    root = Path(out)
    _check_env(plan)
    for name in plan.counts:  # each task with its parameters, here: a bad one fails before work
        _task(name, plan.env, plan.params.get(name, {}))
    plan_path = root / PLAN
    if plan_path.is_file():
        old = json.loads(plan_path.read_text())
        if old != plan.to_json():
            diff = sorted(k for k in plan.to_json() if old.get(k) != plan.to_json()[k])
            raise GenerateError(
                f"{root} holds a generation with other settings ({', '.join(diff)} differ: "
                f"{ {k: old.get(k) for k in diff} }); use another out=DIR or delete it"
            )
    elif (root / "meta" / "info.json").exists():
        raise GenerateError(
            f"{root} already holds a dataset not made by this plan; use another out"
        )
    plan_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = plan_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(plan.to_json(), indent=1, sort_keys=True))
    os.replace(tmp, plan_path)
    jobs = [a for a in plan.assignments() if not lerobot.episode_written(root, a[0])]
    n_workers = (os.cpu_count() or 1) if workers == "auto" else int(workers)
    if n_workers < 1:
        raise GenerateError(f"data.workers must be auto or >= 1, got {workers}")
    done_before = len(plan.order) - len(jobs)
    bar = _bar(progress, len(plan.order), done_before)
    try:
        if n_workers == 1 or len(jobs) <= 1:
            for i, name, seed in jobs:
                _generate_one(str(root), i, name, seed, plan.to_json())
                _advance(bar, name)
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(n_workers, mp_context=mp.get_context("spawn")) as pool:
                futures = {
                    pool.submit(_generate_one, str(root), i, name, seed, plan.to_json()): name
                    for i, name, seed in jobs
                }
                for fut in as_completed(futures):
                    fut.result()
                    _advance(bar, futures[fut])
    finally:
        if bar is not None:
            bar[0].stop()
    manifest = manifest_for(plan, extra=manifest_extra)
    lerobot.finalize(root, manifest=manifest, num_episodes=len(plan.order))
    return root


def manifest_for(plan: Plan, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """What a dataset records about how it was made: the plan, the seeds and speakers per task,
    the split's ranges and the package version."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        pkg = version("sa-moe")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        pkg = "unknown"
    seeds: dict[str, list[int]] = {}
    for _, name, seed in plan.assignments():
        seeds.setdefault(name, []).append(seed)
    return {
        "plan": plan.to_json(),
        "seeds": {n: [min(s), max(s)] for n, s in seeds.items()},
        "seed_range": list(splits.SEED_RANGES[plan.split]),
        "speaker_pairs": len(splits.speaker_pairs(plan.split)),
        "sa_moe_version": pkg,
        **dict(extra or {}),
    }


def _bar(progress: bool, total: int, completed: int) -> Any:
    if not progress:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    bar = Progress(
        "generate", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), "{task.description}"
    )
    bar.start()
    return bar, bar.add_task("", total=total, completed=completed)


def _advance(bar: Any, name: str) -> None:
    if bar is not None:
        bar[0].update(bar[1], advance=1, description=name)
