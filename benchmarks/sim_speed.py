"""Simulator speed on one core: steps/s with and without both 128 px cameras, and seconds per
scripted episode per suite (tabletop) / per task (playtable, when importable).

    .venv/bin/python benchmarks/sim_speed.py [--steps 400] [--episodes 5]

Targets (issue 8): >= 200 rendered steps/s for tabletop, >= 100 for playtable.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


def steps_per_second(make, steps: int, seed: int = 0) -> float:
    """Random-action steps/s of a fresh env (reset outside the timing; resets on termination)."""
    env = make()
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    acts = rng.uniform(-1, 1, size=(steps, 7))
    t0 = time.perf_counter()
    for a in acts:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset(seed=seed)
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt


def tabletop(args: argparse.Namespace) -> None:
    from sa_moe.plugins.envs.tabletop import SUITES, TASKS, TabletopEnv

    rows = []
    for robot in ("gripper", "arm"):
        for label, size in (("state only", None), ("2 cameras @128", 128)):
            sps = steps_per_second(
                lambda size=size, robot=robot: TabletopEnv(
                    suite="goal", task=7, image_size=size, robot=robot
                ),
                args.steps,
            )
            rows.append((f"{robot}, {label}", sps))
    print("tabletop (MuJoCo)  random actions, suite goal task 4")
    for label, sps in rows:
        print(f"  {label:<24} {sps:8.0f} steps/s")
    print(
        f"  rendering cost ratio: {rows[0][1] / rows[1][1]:.2f}x  (target >= 200 rendered steps/s)"
    )
    print("  scripted episodes (expert, stop on success; env built outside the timing):")
    print(
        f"  {'suite':<8} {'limit':>5} {'steps':>6} {'s/episode':>10} {'s/ep state':>11} {'success':>8}"
    )
    for suite in SUITES:
        times, times_state, steps, wins, n = [], [], [], 0, 0
        for i in range(args.episodes):
            spec = TASKS[suite][i % len(TASKS[suite])]
            for size, bucket in ((128, times), (None, times_state)):
                env = TabletopEnv(suite=suite, task=spec.index, image_size=size)
                env.reset(seed=i)  # build and warm outside the timing
                t0 = time.perf_counter()
                ep = env.record(seed=i)
                bucket.append(time.perf_counter() - t0)
                env.close()
                if size:
                    steps.append(ep.steps)
                    wins += ep.success
                    n += 1
        print(
            f"  {suite:<8} {TASKS[suite][0].max_steps:>5} {np.mean(steps):6.0f} "
            f"{np.mean(times):10.3f} {np.mean(times_state):11.3f} {wins:>4}/{n}"
        )


def playtable(args: argparse.Namespace) -> None:
    from sa_moe.plugins.envs.playtable import PlayTableEnv

    rows = []
    for label, cams in (("state only", ()), ("2 cameras @128", ("rgb_static", "rgb_gripper"))):
        sps = steps_per_second(
            lambda cams=cams: PlayTableEnv(task="open_drawer", image_size=128, cameras=cams),
            args.steps,
        )
        rows.append((label, sps))
    print("playtable (PyBullet)  random actions, task open_drawer")
    for label, sps in rows:
        print(f"  {label:<16} {sps:8.0f} steps/s")
    print(
        f"  rendering cost ratio: {rows[0][1] / rows[1][1]:.2f}x  (target >= 100 rendered steps/s)"
    )
    print("  scripted episodes (expert, both cameras @128):")
    for task in ("open_drawer", "move_slider_left", "turn_on_lightbulb", "lift_red_block_table"):
        env = PlayTableEnv(task=task, image_size=128)
        t0 = time.perf_counter()
        try:
            ep = env.record(seed=0)
        except Exception as e:  # noqa: BLE001 - report, keep benchmarking
            print(f"  {task:<24} failed: {e}")
            env.close()
            continue
        dt = time.perf_counter() - t0
        env.close()
        print(f"  {task:<24} {ep.steps:5d} steps {dt:8.3f} s/episode success={ep.success}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=400, help="timed random steps per setting")
    ap.add_argument("--episodes", type=int, default=5, help="scripted episodes per suite")
    args = ap.parse_args()
    tabletop(args)
    if importlib.util.find_spec("sa_moe.plugins.envs.playtable") is not None:
        print()
        try:
            playtable(args)
        except Exception as e:  # noqa: BLE001 - the tabletop numbers above still stand
            print(f"playtable: failed to run ({type(e).__name__}: {e})")
    else:
        print("\nplaytable: sa_moe.plugins.envs.playtable not importable, skipped")


if __name__ == "__main__":
    main()
