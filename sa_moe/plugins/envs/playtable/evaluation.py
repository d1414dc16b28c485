"""CALVIN's chain evaluation on the play table: the protocol lives in ``sa_moe.eval.chains``;
this builds the env and samples the chains for it."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from sa_moe.eval.chains import ChainResult, Policy, run_chains

from .env import CAMERAS, EP_LEN, PlayTableEnv
from .tasks import sample_chains

__all__ = ["ChainResult", "evaluate_chains"]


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
    """Run ``n_chains`` CALVIN chains (``sa_moe.eval.chains.run_chains``). Pass ``env`` to reuse
    one (a ``PlayTableEnv``, or the real CALVIN through ``calvin_adapter.CalvinEnv``), else one
    is built from ``cameras`` and ``env_kwargs`` and closed at the end."""
    if n_chains < 1:
        raise ValueError(f"evaluate_chains: n_chains must be >= 1, got {n_chains}")
    own = env is None
    env = env or PlayTableEnv(task=None, cameras=cameras, **env_kwargs)
    try:
        chains = sample_chains(n_chains, seed, chain_len)
        return run_chains(env, policy_factory, chains, seed=seed, ep_len=ep_len)
    finally:
        if own:
            env.close()
