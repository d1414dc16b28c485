"""Evaluation speed: episodes per minute per suite, and the default evaluation's wall time.

    .venv/bin/python benchmarks/eval_speed.py [--episodes 2] [--policies model,scripted]
        [--experiment ellsa] [--full]

Each suite (the speech-only tasks, the four tabletop suites through ``speech_manipulation``,
the other tabletop tasks, the playtable chains) is evaluated with ``--episodes`` test episodes
in one process (``sa_moe.eval.driver.evaluate``, workers=1, no plots), after a warm-up that builds
the experiment; the table shows episodes per minute and simulated seconds per wall second. The
untrained tiny model never succeeds, so its acting episodes run to the step limit: the slowest
case. The default evaluation (every tabletop task, ``eval.episodes`` each, one worker per core)
is estimated from the measured rates (``--full`` runs it instead).

The last line is ``eval_episodes_per_minute: X`` (the model policy, every suite's episodes over
their total wall time).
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

SUITES = [  # (name, task, env, task params)
    ("asr", "asr", "tabletop", {}),
    ("spoken_qa", "spoken_qa", "tabletop", {}),
    ("spatial", "speech_manipulation", "tabletop", {"suites": ["spatial"]}),
    ("object", "speech_manipulation", "tabletop", {"suites": ["object"]}),
    ("goal", "speech_manipulation", "tabletop", {"suites": ["goal"]}),
    ("long", "speech_manipulation", "tabletop", {"suites": ["long"]}),
    ("speaking_while_acting", "speaking_while_acting", "tabletop", {}),
    ("context_vqa", "context_vqa", "tabletop", {}),
    ("defective_instruction", "defective_instruction", "tabletop", {}),
    ("barge_in", "barge_in", "tabletop", {}),
    ("calvin_chain", "calvin_chain", "playtable", {}),
]


def plan(cfg, task, env, params, policy, episodes, offset=0):
    from sa_moe.eval.driver import EvalPlan
    from sa_moe.eval.live import PlaySettings

    return EvalPlan(
        experiment=str(cfg.name),
        tasks=[task],
        split="test",
        episodes=episodes,
        seed_offset=offset,
        env=env,
        settings=PlaySettings(policy=policy, experiment=str(cfg.name), checkpoint="none"),
        block_seconds=float(cfg.layout.block_seconds),
        params={task: params} if params else {},
    )


def main() -> None:
    from sa_moe.conf import compose
    from sa_moe.eval.driver import default_tasks, evaluate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--policies", default="model,scripted")
    ap.add_argument("--experiment", default="ellsa")
    ap.add_argument("--full", action="store_true", help="run the default evaluation too")
    args = ap.parse_args()
    cfg = compose([f"experiment={args.experiment}"])
    root = Path(tempfile.mkdtemp(prefix="eval_speed_"))
    rates: dict[tuple[str, str], float] = {}
    totals: dict[str, list[float]] = {}  # policy -> [episodes, wall seconds]
    print(
        f"{'policy':9s} {'suite':22s} {'episodes':>8s} {'wall s':>8s} {'ep/min':>8s} {'sim s/wall s':>12s}"
    )
    for policy in args.policies.split(","):
        t0 = time.perf_counter()  # warm-up: the build, imports, espeak, the simulators
        warm_plan = plan(
            cfg, "speech_manipulation", "tabletop", {"suites": ["object"]}, policy, 1, 90_000
        )
        evaluate(warm_plan, root / f"warm-{policy}",
                 cfg=cfg, workers=1, progress=False, plots=False)  # fmt: skip
        warm = time.perf_counter() - t0
        for name, task, env, params in SUITES:
            p = plan(cfg, task, env, params, policy, args.episodes)
            t0 = time.perf_counter()
            res = evaluate(
                p, root / f"{policy}-{name}", cfg=cfg, workers=1, progress=False, plots=False
            )
            wall = time.perf_counter() - t0
            sim = sum(len(e.blocks) * e.block_seconds for e in res.episodes)
            n = len(res.episodes)
            crashed = [e.name for e in res.episodes if e.error]
            if crashed:
                print(f"{policy:9s} {name:22s} crashed: {crashed} (see {root})")
            if n:
                rates[(policy, name)] = n / (wall / 60.0)
                tot = totals.setdefault(policy, [0.0, 0.0])
                tot[0], tot[1] = tot[0] + n, tot[1] + wall
                print(
                    f"{policy:9s} {name:22s} {n:8d} {wall:8.1f} {rates[(policy, name)]:8.2f} {sim / wall:12.2f}"
                )
            else:
                print(f"{policy:9s} {name:22s} {'n/a (nothing to play)':>40s}")
        print(f"{policy:9s} (warm-up: build and first episode {warm:.1f} s)")
    model = [v for (pol, _), v in rates.items() if pol == "model"]
    if model:
        table = {s[0]: rates[("model", s[0])] for s in SUITES if ("model", s[0]) in rates}
        per_task = {
            "speech_manipulation": sum(table[s] for s in ("spatial", "object", "goal", "long")) / 4
        }
        per_task.update(
            {s: r for s, r in table.items() if s not in ("spatial", "object", "goal", "long")}
        )
        episodes = int(cfg.eval.episodes)
        workers = os.cpu_count() or 1
        minutes = (
            sum(episodes / per_task[t] for t in default_tasks("tabletop") if t in per_task)
            / workers
        )
        print(f"default evaluation (tabletop: {', '.join(default_tasks('tabletop'))}; {episodes} each, "
              f"{workers} workers): about {minutes:.1f} min estimated from the rates above")  # fmt: skip
        if args.full:
            from rich.console import Console

            from sa_moe.commands.eval import plan_from_config

            full = plan_from_config(cfg, Console())
            t0 = time.perf_counter()
            evaluate(full, root / "full", cfg=cfg, progress=False, plots=False)
            print(f"default evaluation measured: {(time.perf_counter() - t0) / 60:.1f} min")
        n, wall = totals["model"]
        print(f"eval_episodes_per_minute: {n / (wall / 60.0):.2f}")


if __name__ == "__main__":
    main()
