"""``sa-moe data generate | describe | import``: episode datasets from tasks or LeRobot data.

    sa-moe data generate task=asr split=train episodes=200 out=DIR
    sa-moe data generate 'data.tasks={speech_manipulation: 2, barge_in: 1}' env=playtable out=DIR
    sa-moe data describe DIR
    sa-moe data import PATH out=DIR [data.key_map=libero_lerobot] [data.out_of_range=report]
    sa-moe data cache DIR experiment=ellsa     the tokenized cache of DIR for that experiment

This is the one place that reads ``cfg.data``; generation, the reader and the importer receive
objects. Bad settings are refused before anything is generated.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from rich.console import Console
from rich.table import Table

from sa_moe.errors import SaMoeError
from sa_moe.tasks import splits


class DataConfigError(SaMoeError, ValueError):
    """A ``data.*`` setting that cannot work (names the key, the value and the fix)."""


def _out(cfg: DictConfig, what: str) -> Path:
    out = cfg.get("out") or (cfg.get("run") or {}).get("out_dir")
    if not out:
        raise DataConfigError(f"sa-moe data {what} writes a dataset: pass out=DIR")
    return Path(str(out))


def _mixture(cfg: DictConfig) -> dict[str, float]:
    data = cfg.data
    if cfg.get("tasks") is not None:
        raise DataConfigError(
            f"tasks={OmegaConf.to_container(cfg.tasks) if OmegaConf.is_config(cfg.tasks) else cfg.tasks!r} "
            "is sa-moe eval's list of task plugins; a dataset's mixture is "
            "data.tasks={asr: 1.0, spoken_qa: 2.0} (or task=asr)"
        )
    tasks = OmegaConf.to_container(data.tasks) if data.get("tasks") else {}
    if isinstance(tasks, list):  # data.tasks=[asr,spoken_qa]: equal weights
        tasks = dict.fromkeys(tasks, 1.0)
    if not isinstance(tasks, dict):
        raise DataConfigError(
            f"data.tasks={tasks!r} must map task -> weight: data.tasks={{asr: 1.0, spoken_qa: 2.0}}"
        )
    if cfg.get("task"):
        if tasks:
            raise DataConfigError(
                f"task={cfg.task} and data.tasks={tasks} both given; use one (task=X is "
                "data.tasks={X: 1.0})"
            )
        tasks = {str(cfg.task): 1.0}
    return {str(k): float(v) for k, v in tasks.items()}


def _int(data: DictConfig, key: str, lo: int = 0) -> int:
    value = data.get(key)
    try:
        out = int(value)
    except (TypeError, ValueError):
        raise DataConfigError(f"data.{key}={value!r} is not an integer") from None
    if out < lo:
        raise DataConfigError(f"data.{key}={out} must be >= {lo}")
    return out


def generate_command(cfg: DictConfig, console: Console) -> None:
    """``sa-moe data generate``: the plan is checked in full before any episode is made."""
    from sa_moe.data.generate import generate, make_plan

    data = cfg.data
    out = _out(cfg, "generate")
    episodes = cfg.get("episodes") if cfg.get("episodes") is not None else data.episodes
    split = str(cfg.get("split") or data.split)
    env = str(cfg.env._plugin_) if cfg.get("env") is not None else None
    params = OmegaConf.to_container(data.params) if data.get("params") else {}
    plan = make_plan(
        _mixture(cfg),
        split,
        int(episodes),
        env=env,
        seed_offset=_int(cfg if cfg.get("seed_offset") is not None else data, "seed_offset"),
        image_size=_int(data, "image_size", 8),
        params=params,
    )
    workers = data.get("workers", "auto")
    if workers != "auto":
        workers = _int(data, "workers", 1)
    console.print(
        f"generating {sum(plan.counts.values())} episodes of {plan.counts} ({split}, env {env}) "
        f"into {out}"
    )
    generate(out, plan, workers=workers, progress=bool(data.get("progress", True)))
    describe_dataset(out, cfg, console)


# --------------------------------------------------------------------------- describe
def split_table() -> Table:
    """Seed ranges and speaker sets of every split."""
    t = Table(title="splits")
    for col in ("split", "seeds", "speakers (voice+variant pairs)", "examples", "paraphrases"):
        t.add_column(col)
    for s in splits.describe_splits():
        t.add_row(s.name, f"[{s.seeds[0]}, {s.seeds[1]})", str(s.speakers), " ".join(s.voices),
                  s.paraphrases)  # fmt: skip
    return t


def dataset_summary(path: Path, block_seconds: float) -> dict[str, Any]:
    """Counts per task/split, frames, seconds, blocks at ``block_seconds``, words per answer."""
    from sa_moe.data.lerobot import LeRobotDataset

    ds = LeRobotDataset(path)
    rows = ds.episodes_table()
    counts: Counter[tuple[str, str]] = Counter()
    frames: Counter[str] = Counter()
    seconds: Counter[str] = Counter()
    blocks: Counter[str] = Counter()
    answers: Counter[str] = Counter()
    words: Counter[str] = Counter()
    import math

    for row in rows:
        meta = row.get("meta") or {}
        task = str(meta.get("task") or "lerobot")
        counts[(task, str(meta.get("split") or "-"))] += 1
        frames[task] += int(row.get("length", 0))
        dur = float(meta.get("duration") or row.get("length", 0) / max(ds.fps or 1, 1e-9))
        seconds[task] += dur
        blocks[task] += math.ceil(dur / block_seconds - 1e-9)
        for a in meta.get("answers", []):
            answers[task] += 1
            words[task] += len(str(a["text"]).split())
    return {
        "path": str(path),
        "version": ds.version,
        "fps": ds.fps,
        "episodes": len(rows),
        "counts": {f"{t}/{s}": n for (t, s), n in sorted(counts.items())},
        "per_task": {
            t: {
                "episodes": sum(n for (tt, _), n in counts.items() if tt == t),
                "frames": frames[t],
                "seconds": round(seconds[t], 2),
                "blocks": blocks[t],
                "answers": answers[t],
                "words_per_answer": round(words[t] / answers[t], 2) if answers[t] else 0.0,
            }
            for t in sorted({t for t, _ in counts})
        },
        "manifest": (ds.info.get("sa_moe") or {}).get("manifest"),
        "features": sorted(ds.features),
    }


def token_summary(path: Path, system: Any, sample: int = 20) -> dict[str, dict[str, float]]:
    """Per task, over up to ``sample`` episodes cut for ``system``'s layout: mean ids per block
    of each segment (speech: embeddings; text: answer ids, ``<|silence|>`` excluded; action: FAST
    ids of the blocks that act) and the sequence rows per episode (full context, no windows)."""
    from sa_moe.data.lerobot import LeRobotDataset
    from sa_moe.data.timeline import episode_timeline
    from sa_moe.sequence import tokens as tk

    ds = LeRobotDataset(path)
    by_task: dict[str, list[int]] = {}
    for row in ds.episodes_table():
        task = str((row.get("meta") or {}).get("task") or "lerobot")
        by_task.setdefault(task, []).append(int(row["episode_index"]))
    out: dict[str, dict[str, float]] = {}
    for task, idx in sorted(by_task.items()):
        sums: Counter[str] = Counter()
        counts: Counter[str] = Counter()
        rows = blocks = 0
        for i in idx[:sample]:
            ep = ds.episode(i)
            tl = episode_timeline(ep, system, encode_inputs=False)
            builder = system.sequence_builder(mode=ep.mode, apply_history=False)
            rows += builder.build(tl).length
            blocks += tl.num_blocks
            for blk in tl.blocks:
                for seg, content in blk.content.items():
                    n = content if isinstance(content, int) else len(content)
                    if not isinstance(content, int):
                        n = sum(1 for c in content if c != tk.SILENCE)
                    if n:
                        sums[seg] += n
                        counts[seg] += 1
        n_eps = min(len(idx), sample)
        out[task] = {f"{seg}/block": round(sums[seg] / counts[seg], 1) for seg in sorted(sums)}
        out[task]["blocks/episode"] = round(blocks / n_eps, 1)
        out[task]["rows/episode"] = round(rows / n_eps, 1)
    return out


def describe_dataset(path: Path, cfg: DictConfig, console: Console) -> dict[str, Any]:
    """Print (and return) ``dataset_summary`` and the split table."""
    block = float(cfg.layout.block_seconds) if cfg.get("layout") is not None else 1.0
    s = dataset_summary(Path(path), block)
    console.print(f"{s['path']}: LeRobot {s['version']}, {s['episodes']} episodes, fps {s['fps']}")
    t = Table(title=f"episodes (blocks of {block:g} s)")
    for col in ("task", "episodes", "frames", "seconds", "blocks", "answers", "words/answer"):
        t.add_column(col)
    for task, v in s["per_task"].items():
        t.add_row(task, *(str(v[k]) for k in ("episodes", "frames", "seconds", "blocks",
                                               "answers", "words_per_answer")))  # fmt: skip
    console.print(t)
    console.print("per task/split: " + ", ".join(f"{k}: {n}" for k, n in s["counts"].items()))
    if s["manifest"]:
        plan = s["manifest"].get("plan", {})
        console.print(
            f"made by sa-moe {s['manifest'].get('sa_moe_version')}: split {plan.get('split')}, "
            f"seed offset {plan.get('seed_offset')}, seeds {s['manifest'].get('seeds')}"
        )
    if cfg.get("name"):  # an experiment is selected: its block and token statistics
        tokens = token_summary(Path(path), _system(cfg), int(cfg.data.get("sample", 20)))
        cols = sorted({k for v in tokens.values() for k in v})
        t = Table(title=f"ids per block (where present) for {cfg.name}, first "
                  f"{cfg.data.get('sample', 20)} episodes per task")  # fmt: skip
        t.add_column("task")
        for c in cols:
            t.add_column(c)
        for task, v in tokens.items():
            t.add_row(task, *(str(v.get(c, "-")) for c in cols))
        console.print(t)
        s["tokens"] = tokens
    console.print(split_table())
    if cfg.data.get("json"):
        print(json.dumps(s, indent=1, default=str))
    return s


def describe_command(cfg: DictConfig, console: Console) -> None:
    """``sa-moe data describe PATH``."""
    path = cfg.data.get("path")
    if not path:
        console.print(split_table())
        return
    if not Path(str(path)).exists():
        raise DataConfigError(f"data describe: {path} does not exist; pass a dataset directory")
    describe_dataset(Path(str(path)), cfg, console)


# --------------------------------------------------------------------------- import
def import_command(cfg: DictConfig, console: Console) -> None:
    """``sa-moe data import PATH out=DIR``: a LeRobot dataset into ours (speech added)."""
    from sa_moe.data.importer import import_dataset

    data = cfg.data
    src = data.get("path")
    if not src or not Path(str(src)).exists():
        raise DataConfigError(f"data import needs an existing dataset PATH, got {src!r}")
    out = _out(cfg, "import")
    key_map = data.get("key_map") or "auto"
    policy = str(data.get("out_of_range") or "refuse")
    if policy not in ("refuse", "report"):
        raise DataConfigError(f"data.out_of_range={policy!r}: choose refuse or report")
    split = str(cfg.get("split") or data.split)
    splits.check_split(split, allow_unseen=True)
    normalizer = _action_normalizer(cfg)
    import_dataset(
        Path(str(src)),
        out,
        key_map=None if key_map == "auto" else str(key_map),
        split=split,
        normalizer=normalizer,
        out_of_range=policy,
    )
    describe_dataset(out, cfg, console)


def _action_normalizer(cfg: DictConfig) -> Any:
    """The experiment's action tokenizer's normaliser (None when it has none)."""
    if cfg.get("tokenizers") is None or not cfg.tokenizers.get("action"):
        return None
    from sa_moe.build import build

    system = build(cfg, parts=("tokenizers",))
    tok = system.tokenizers.get("action")
    return getattr(tok, "normalizer", None)


# --------------------------------------------------------------------------- cache
def _system(cfg: DictConfig) -> Any:
    from sa_moe.build import build

    return build(cfg, parts=("model", "tokenizers", "encoders", "modalities", "layout"))


def cache_command(cfg: DictConfig, console: Console) -> None:
    """``sa-moe data cache DIR experiment=X``: build (or complete) DIR's tokenized cache."""
    import time

    from sa_moe.data.cache import dataset_cache, dataset_cache_root

    path = _dataset_path(cfg, "cache")
    system = _system(cfg)
    root = dataset_cache_root(path, system)
    console.print(f"token cache of {path} for {cfg.get('name') or 'this config'}: {root}")
    t0 = time.perf_counter()
    cache = dataset_cache(path, system)
    size = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
    console.print(
        f"{len(cache)} episodes cached in {time.perf_counter() - t0:.1f} s, "
        f"{size / 1e6:.2f} MB ({cache.manifest['fingerprints']['block_seconds']} s blocks)"
    )


def _dataset_path(cfg: DictConfig, what: str) -> Path:
    path = cfg.data.get("path")
    if not path or not Path(str(path)).exists():
        raise DataConfigError(f"sa-moe data {what} needs an existing dataset PATH, got {path!r}")
    return Path(str(path))


DATA_COMMANDS = {
    "cache": cache_command,
    "generate": generate_command,
    "describe": describe_command,
    "import": import_command,
}
