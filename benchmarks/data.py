"""Data pipeline speed on one core: generation, reading for training, and sizes on disk.

    .venv/bin/python benchmarks/data.py [--episodes 2] [--experiment ellsa] [--batch 2]

1. episodes generated per second per task (one process; tabletop for the tasks that act,
   playtable for calvin_chain), with the simulated seconds per wall second;
2. training blocks read per second (LeRobot files -> ``training_example`` through the tokenized
   cache, and without it) against the blocks one tiny training step consumes per second
   (forward + backward + AdamW on a batch of ``--batch`` episodes): reading must never be the
   bottleneck, so the ratio should be well above 1;
3. dataset and cache size per 1,000 episodes.

The last line is ``read_over_train_blocks_per_s: X``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

torch.set_num_threads(1)

TASKS = [
    ("asr", None),
    ("spoken_qa", None),
    ("speech_manipulation", "tabletop"),
    ("speaking_while_acting", "tabletop"),
    ("context_vqa", "tabletop"),
    ("defective_instruction", "tabletop"),
    ("barge_in", "tabletop"),
    ("calvin_chain", "playtable"),
]


def dir_size(path: Path) -> int:
    """Bytes of every file under ``path``."""
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def generation(root: Path, episodes: int) -> tuple[list[tuple], Path]:
    """Generate ``episodes`` per task; returns table rows and the tabletop dataset's root."""
    from sa_moe.data import lerobot
    from sa_moe.plugins.speech.tts import EspeakSynthesizer
    from sa_moe.tasks import make_task, splits

    voice = EspeakSynthesizer(cache_dir=root / "tts")
    rows = []
    table = root / "tabletop"
    n = 0
    for name, env in TASKS:
        task = make_task(name, voice, env=env)
        task.episode(splits.episode_seed("train", 999), "train")  # warm: imports, env, espeak
        t0 = time.perf_counter()
        sim = 0.0
        for j in range(episodes):
            ep = task.episode(splits.episode_seed("train", j), "train")
            sim += ep.duration
            if env != "playtable":
                lerobot.write_episode(table, n, ep)
                n += 1
        dt = time.perf_counter() - t0
        rows.append((name, env or "-", episodes / dt, sim / dt))
    lerobot.finalize(table, manifest={"benchmark": True}, num_episodes=n)
    return rows, table


def reading(table: Path, experiment: str, batch: int) -> dict[str, float]:
    """Blocks/s read (cached, uncached) vs consumed by one training step; sizes."""
    from sa_moe.builders import experiment as build_experiment
    from sa_moe.data.cache import dataset_cache, dataset_cache_root
    from sa_moe.data.lerobot import LeRobotDataset
    from sa_moe.data.timeline import training_example

    system = build_experiment(
        experiment, parts=("model", "tokenizers", "encoders", "modalities", "layout")
    )
    ds = LeRobotDataset(table)
    n = ds.num_episodes
    t0 = time.perf_counter()
    cache = dataset_cache(table, system)
    build_s = time.perf_counter() - t0

    def read(use_cache: bool) -> tuple[float, list]:
        t0 = time.perf_counter()
        blocks, examples = 0, []
        for i in range(n):
            # with the cache, the VQ codes are there: no video is decoded
            ep = ds.episode(i, frame_keys=[] if use_cache else None)
            ex = training_example(ep, system, cache=cache if use_cache else None, key=i)
            blocks += ex.timeline.num_blocks
            examples.append(ex)
        return blocks / (time.perf_counter() - t0), examples

    cached, examples = read(True)
    uncached, _ = read(False)
    # one training step on `batch` episodes of one mode
    default = [ex for ex in examples if ex.meta["mode"] == "default"][:batch]
    model = system.model
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-4, betas=(0.9, 0.95))
    builder = system.sequence_builder(apply_history=False)

    def step() -> None:
        tls = [ex.encode(system) for ex in default]
        b = builder.build(tls)
        out = model(**b.model_inputs())
        model.loss(out, b.labels).backward()
        opt.step()
        opt.zero_grad(set_to_none=True)

    step()  # warm
    t0 = time.perf_counter()
    reps = 2
    for _ in range(reps):
        step()
    step_s = (time.perf_counter() - t0) / reps
    consumed = sum(ex.timeline.num_blocks for ex in default) / step_s
    return {
        "episodes": n,
        "cache_build_s_per_episode": build_s / n,
        "read_blocks_per_s_cached": cached,
        "read_blocks_per_s_uncached": uncached,
        "train_step_s": step_s,
        "train_blocks_per_s": consumed,
        "dataset_mb_per_1000": (dir_size(table) - dir_size(table / "cache")) / n * 1000 / 1e6,
        "cache_mb_per_1000": dir_size(dataset_cache_root(table, system)) / n * 1000 / 1e6,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=2, help="episodes per task (default 2)")
    ap.add_argument("--experiment", default="ellsa", help="the layout read for (default ellsa)")
    ap.add_argument("--batch", type=int, default=2, help="episodes per training step (default 2)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows, table = generation(Path(tmp), args.episodes)
        print(f"{'task':24s} {'env':10s} {'episodes/s':>11s} {'sim s / s':>10s}   (one core)")
        for name, env, eps, sim in rows:
            print(f"{name:24s} {env:10s} {eps:11.3f} {sim:10.2f}")
        r = reading(table, args.experiment, args.batch)
    print(f"\n{args.experiment}: {r['episodes']} episodes (speech-only and tabletop tasks)")
    print(f"  token cache build        {r['cache_build_s_per_episode'] * 1e3:8.0f} ms / episode")
    print(f"  read, cached             {r['read_blocks_per_s_cached']:8.0f} blocks/s")
    print(f"  read, uncached           {r['read_blocks_per_s_uncached']:8.0f} blocks/s")
    print(f"  tiny train step          {r['train_step_s'] * 1e3:8.0f} ms "
          f"= {r['train_blocks_per_s']:.0f} blocks/s consumed")  # fmt: skip
    print(f"  dataset                  {r['dataset_mb_per_1000']:8.0f} MB / 1000 episodes")
    print(f"  token cache              {r['cache_mb_per_1000']:8.0f} MB / 1000 episodes")
    print(
        f"read_over_train_blocks_per_s: {r['read_blocks_per_s_cached'] / r['train_blocks_per_s']:.2f}"
    )


if __name__ == "__main__":
    main()
