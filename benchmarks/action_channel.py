"""The ceiling the action channel puts on imitation: demonstrations replayed open loop.

Each speech-manipulation episode of a suite (generated here, seeded) is replayed in its own scene
four ways: the recorded 20 Hz actions (the demonstrator: 100% by construction); the chunks the
model is trained on (``resample``: 10 frames per 1 s block, the mean of each pair of steps'
deltas and the last gripper, each held 2 steps, as the runtime plays them); those chunks through
the action normaliser only (its clip to the fitted 1%/99% quantiles); and those chunks
through the FAST tokenizer and back (``target`` -> ``decode``: exactly what a perfect model's ids
would execute). A perfect imitator of the token targets succeeds at most as often as the last.

    .venv/bin/python benchmarks/action_channel.py [--suite goal] [--episodes 20] [--fast DIR]

Last line: ``tokens_success_ratio: <tokens / recorded>``.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


def replay(env, actions, steps_per_action: int = 1) -> bool:
    """Step ``actions`` [N, 7] (each held ``steps_per_action`` steps); success at any step."""
    ok = False
    for a in actions:
        for _ in range(steps_per_action):
            _, _, _, _, info = env.step(a)
            ok = ok or bool(info.get("success"))
    return ok


def main() -> None:
    from sa_moe.builders import experiment
    from sa_moe.data.timeline import _chunks, plan_episode
    from sa_moe.plugins.envs.tabletop.suites import TASKS
    from sa_moe.tasks import make_task
    from sa_moe.tasks.rollout import make_env

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", default="goal")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--fast", default=None, help="another FAST tokenizer directory to try")
    args = p.parse_args()

    system = experiment("ellsa", parts=("tokenizers", "encoders", "modalities", "layout", "voice"))
    task = make_task("speech_manipulation", system.voice, env="tabletop", suites=[args.suite])
    names = {s: [t.name for t in TASKS[s]] for s in TASKS}
    rates: dict[str, list[bool]] = {"recorded": [], "resampled": [], "clipped": [], "tokens": []}
    for i in range(args.episodes):
        ep = task.episode(1_000_000 + i, "train")
        plan = plan_episode(ep, system)
        (seg, mod, src, _) = plan.series[0]
        if args.fast and i == 0:
            from sa_moe.plugins.action import FastActionTokenizer

            mod.tokenizer = FastActionTokenizer.from_pretrained(args.fast)
        chunks = _chunks(plan, seg, mod, src)
        suite, name = ep.env_task.split("/")
        node = {"_plugin_": "tabletop", "suite": suite, "task": names[suite].index(name)}
        spb = int(round(plan.steps_per_block))
        per_frame = max(1, spb // int(seg.budget))
        for mode in rates:
            env = make_env(node, 64, cameras=())
            try:
                env.reset(seed=ep.seed)
                if mode == "recorded":
                    rates[mode].append(replay(env, ep.actions))
                    continue
                ok, gripper = False, -1.0
                for k in range(int(np.ceil(len(ep.actions) / spb))):
                    if k not in chunks:  # a hold: no motion, the gripper as it was
                        hold = np.zeros((spb, 7))
                        hold[:, 6] = gripper
                        ok = replay(env, hold) or ok
                        continue
                    acts = np.asarray(chunks[k])
                    if mode == "tokens":
                        acts = np.asarray(mod.decode(seg, list(mod.target(seg, acts))).actions)
                    elif mode == "clipped":  # the normaliser's quantile clip only, no FAST
                        norm = mod.normalizer
                        arm = norm.unnormalize(norm.normalize(acts))
                        acts = np.concatenate([arm[:, :6], acts[:, 6:]], axis=1)
                    ok = replay(env, acts, per_frame) or ok
                    gripper = float(acts[-1, 6])
                rates[mode].append(ok)
            finally:
                env.close()
        print(f"episode {i} {ep.env_task}: " + " ".join(f"{m}={r[-1]}" for m, r in rates.items()))
    for mode, r in rates.items():
        print(f"{mode}_success: {np.mean(r):.3f}")
    print(
        f"tokens_success_ratio: {np.mean(rates['tokens']) / max(np.mean(rates['recorded']), 1e-9):.3f}"
    )


if __name__ == "__main__":
    main()
