"""CALVIN's long-horizon evaluation on the play table: chains of 5 instructions, each feasible
from the state the previous ones leave, 360 steps per subtask, a chain stops at its first
failure; the metric is the average number of subtasks completed in a row."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .env import CAMERAS, EP_LEN, PlayTableEnv
from .tasks import sample_chains

Policy = Callable[[dict[str, np.ndarray]], Any]


@dataclass
class ChainResult:
    """Outcome of ``evaluate_chains``.

    avg_len: mean number of consecutive subtasks completed (0..5); success_rates[k-1]: fraction
    of chains that completed at least k subtasks; chains: (start state, sequence, completed) per
    chain; task_success: task -> [successes, attempts].
    """

    avg_len: float
    success_rates: list[float]
    chains: list[tuple[dict, tuple[str, ...], int]]
    task_success: dict[str, list[int]] = field(default_factory=dict)


def evaluate_chains(
    policy_factory: Callable[[PlayTableEnv], Policy],
    n_chains: int,
    seed: int = 0,
    cameras: Sequence[str] = CAMERAS,
    ep_len: int = EP_LEN,
    chain_len: int = 5,
    env: PlayTableEnv | None = None,
    **env_kwargs: Any,
) -> ChainResult:
    """Run ``n_chains`` CALVIN chains. ``policy_factory(env)`` returns a policy ``obs -> action``;
    it may read ``env.instruction``; its ``reset()`` (if any) is called before each subtask, as
    CALVIN resets the model. Pass ``env`` to reuse one (a ``PlayTableEnv``, or the real CALVIN
    through ``calvin_adapter.CalvinEnv``), else one is built from ``cameras`` and ``env_kwargs``
    and closed at the end."""
    if n_chains < 1:
        raise ValueError(f"evaluate_chains: n_chains must be >= 1, got {n_chains}")
    own = env is None
    env = env or PlayTableEnv(task=None, cameras=cameras, **env_kwargs)
    try:
        policy = policy_factory(env)
        chains, counts = [], {}
        for k, (state, seq) in enumerate(sample_chains(n_chains, seed, chain_len)):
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
            chains.append((state, seq, done))
    finally:
        if own:
            env.close()
    lens = np.array([c[2] for c in chains])
    rates = [float(np.mean(lens >= i)) for i in range(1, chain_len + 1)]
    return ChainResult(float(lens.mean()), rates, chains, counts)
