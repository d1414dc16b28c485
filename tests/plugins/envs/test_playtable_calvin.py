"""The optional real-CALVIN adapter: a clear error without it; with it (and a dataset split in
``CALVIN_DATASET``), CALVIN's oracle and protocol behind the play table's interface."""

from __future__ import annotations

import os

import numpy as np
import pytest

from sa_moe.plugins.envs.base import EnvError
from sa_moe.plugins.envs.calvin_adapter import CalvinEnv, calvin_available
from sa_moe.plugins.envs.playtable import evaluate_chains, sample_chains

needs_calvin = pytest.mark.skipif(
    not (calvin_available() and os.environ.get("CALVIN_DATASET")),
    reason="needs calvin_env, calvin_models and a dataset split in CALVIN_DATASET",
)


@pytest.mark.skipif(calvin_available(), reason="calvin_env is installed")
def test_missing_calvin_raises_an_install_hint():
    with pytest.raises(EnvError, match="real CALVIN is not installed.*make\\('playtable'"):
        CalvinEnv(dataset_path="/nonexistent")


@pytest.mark.calvin
@needs_calvin
def test_real_calvin_observations_and_noop_chain():
    env = CalvinEnv()
    try:
        state, seq = sample_chains(1, seed=0)[0]
        obs, _ = env.reset(seed=0, options={"state": state, "task": seq[0]})
        assert obs["robot_obs"].shape == (15,) and obs["scene_obs"].shape == (24,)
        assert obs["rgb_static"].shape == (200, 200, 3) and obs["rgb_gripper"].shape == (84, 84, 3)
        with pytest.raises(EnvError, match="shape"):
            env.step(np.zeros(6))
        res = evaluate_chains(lambda e: lambda o: np.array([0, 0, 0, 0, 0, 0, 1.0]), 2, env=env)
        assert res.avg_len == 0.0
    finally:
        env.close()


def test_adapter_against_the_fake_calvin(monkeypatch, tmp_path):
    from sa_moe.plugins.envs.calvin_adapter import calvin_missing
    from tests.robustness import fake_calvin

    dataset = fake_calvin.install(monkeypatch, tmp_path)
    assert calvin_missing(dataset) is None
    assert "paths.calvin_dataset=DIR" in calvin_missing(tmp_path / "none")
    state, seq = sample_chains(1, seed=0)[0]
    env = CalvinEnv(dataset_path=dataset, image_size=64, cameras=())  # image_size: CALVIN's own
    obs, _ = env.reset(seed=0, options={"state": state, "task": seq[0]})
    assert set(obs) == {"robot_obs", "scene_obs"} and fake_calvin.STARTS == [state]
    fake_calvin.SUCCESS_AFTER[0] = 2
    assert [env.step(np.zeros(7))[4]["success"] for _ in range(2)] == [False, True]
    assert env.max_steps == 360 and env.task_name == seq[0]
    env.close()
