"""Long play-table sweeps (run with ``-m slow``): every task's expert from 50 initial states, and
CALVIN's chain evaluation over many chains."""

from __future__ import annotations

import numpy as np
import pytest

from sa_moe.plugins.envs.playtable import TASK_NAMES, PlayTableEnv, evaluate_chains

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def env():
    e = PlayTableEnv(task="open_drawer", cameras=())
    yield e
    e.close()


@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_solves_45_of_50_initial_states(env, task):
    wins = 0
    for seed in range(50):
        obs, _ = env.reset(seed=seed, options={"task": task})
        expert = env.scripted_demonstrator()
        for _ in range(env.max_steps):
            obs, _, terminated, truncated, info = env.step(expert(obs))
            if terminated or truncated:
                break
        wins += info["success"]
    assert wins >= 45, f"{task}: {wins}/50"


def test_chain_evaluation_expert_near_five_noop_zero():
    res = evaluate_chains(lambda e: e.scripted_demonstrator(), 100, seed=1, cameras=())
    assert res.avg_len >= 4.9, res.task_success
    noop = evaluate_chains(
        lambda e: lambda obs: np.array([0, 0, 0, 0, 0, 0, 1.0]), 20, seed=1, cameras=()
    )
    assert noop.avg_len == 0.0


def test_rendered_chain_matches_state_only_chain():
    # cameras never change the physics: the same chains score the same with rendering on
    a = evaluate_chains(lambda e: e.scripted_demonstrator(), 3, seed=2, cameras=())
    b = evaluate_chains(lambda e: e.scripted_demonstrator(), 3, seed=2, image_size=64)
    assert [c[2] for c in a.chains] == [c[2] for c in b.chains]
