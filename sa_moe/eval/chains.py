"""CALVIN's long-horizon protocol: chains of instructions, each feasible from the state the
previous ones leave, a step limit per subtask, a chain stopping at its first failure; the metrics
are ``sr_i`` (the share of chains that completed at least ``i`` subtasks) and ``avg_len`` (the
mean number completed in a row).

``run_chains`` plays a policy through given chains on any env with CALVIN's conventions
(``reset(seed, options={"state": ...})``, ``set_task``, ``observe``, ``info["success"]``): the play
table or the real CALVIN through its adapter. ``sa_moe.plugins.envs.playtable.evaluate_chains``
samples the chains and builds the env; ``sa-moe eval`` runs the same protocol through the duplex
session (task ``calvin_chain``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

Policy = Callable[[dict[str, np.ndarray]], Any]


@dataclass
class ChainResult:
    """Outcome of ``run_chains``.

    avg_len: mean number of consecutive subtasks completed (0..chain length); success_rates[k-1]:
    fraction of chains that completed at least k subtasks; chains: (start state, sequence,
    completed) per chain; task_success: task -> [successes, attempts].
    """

    avg_len: float
    success_rates: list[float]
    chains: list[tuple[dict, tuple[str, ...], int]]
    task_success: dict[str, list[int]] = field(default_factory=dict)


def chain_rates(completed: Sequence[int], length: int = 5) -> tuple[list[float], float]:
    """(``sr_i`` for i = 1..length, ``avg_len``) of the subtasks each chain completed."""
    if not len(completed):
        raise ValueError("chain_rates: no chains to rate")
    lens = np.asarray(completed)
    return [float(np.mean(lens >= i)) for i in range(1, length + 1)], float(lens.mean())


def run_chains(
    env: Any,
    policy_factory: Callable[[Any], Policy],
    chains: Sequence[tuple[dict, Sequence[str]]],
    *,
    seed: int = 0,
    ep_len: int = 360,
) -> ChainResult:
    """Play ``chains`` ((start state, task sequence) each) on ``env``: ``policy_factory(env)``
    returns a policy ``obs -> action``; it may read ``env.instruction``; its ``reset()`` (if any)
    is called before each subtask, as CALVIN resets the model; ``ep_len`` steps per subtask."""
    if not chains:
        raise ValueError("run_chains: no chains given")
    policy = policy_factory(env)
    out, counts = [], {}
    length = max(len(seq) for _, seq in chains)
    for k, (state, seq) in enumerate(chains):
        env.reset(seed=seed * 1_000_003 + k, options={"state": state})
        done = 0
        for task in seq:
            env.set_task(task)
            if hasattr(policy, "reset"):
                policy.reset()
            obs = env.observe()
            ok = False
            for _ in range(ep_len):
                obs, _, _, _, info = env.step(policy(obs))
                if info["success"]:
                    ok = True
                    break
            counts.setdefault(task, [0, 0])
            counts[task][0] += int(ok)
            counts[task][1] += 1
            if not ok:
                break
            done += 1
        out.append((state, tuple(seq), done))
    rates, avg = chain_rates([c[2] for c in out], length)
    return ChainResult(avg, rates, out, counts)
