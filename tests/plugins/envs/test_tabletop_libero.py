"""The optional real-LIBERO adapter: a clear error without LIBERO, the protocol with it."""

from __future__ import annotations

import numpy as np
import pytest

from sa_moe.plugins.envs.base import EnvError
from sa_moe.plugins.envs.libero_adapter import (
    MAX_STEPS,
    NOOP,
    SUITE_NAMES,
    LiberoEnv,
    libero_available,
)


def test_protocol_constants_match_openvla():
    assert MAX_STEPS == {"spatial": 220, "object": 280, "goal": 300, "long": 520, "libero_90": 400}
    assert SUITE_NAMES["long"] == "libero_10"
    np.testing.assert_array_equal(NOOP, [0, 0, 0, 0, 0, 0, -1])


def test_unknown_suite_is_a_clear_error():
    with pytest.raises(EnvError, match="unknown suite 'libero_100'"):
        LiberoEnv(suite="libero_100")


@pytest.mark.skipif(libero_available(), reason="LIBERO is installed")
def test_missing_libero_says_how_to_get_it():
    with pytest.raises(EnvError, match="optional extra.*make\\('tabletop'"):
        LiberoEnv(suite="spatial", task=0)


def test_registered_as_env_plugin():
    from sa_moe.registry import lookup

    assert lookup("env", "libero") is LiberoEnv


@pytest.mark.libero
@pytest.mark.skipif(not libero_available(), reason="needs the real LIBERO (optional extra)")
def test_real_libero_reset_step_and_flip():
    env = LiberoEnv(suite="spatial", task=0, image_size=64)
    obs, info = env.reset(seed=0)
    assert obs["agentview_image"].shape == (64, 64, 3) and not info["success"]
    assert env.instruction and env.max_steps == 220
    obs2, r, term, trunc, info = env.step(NOOP)
    assert info["steps"] == 1 and obs2["robot0_eef_pos"].shape == (3,)
    with pytest.raises(EnvError, match="NaN"):
        env.step([np.nan] * 7)
    env.close()


@pytest.mark.libero
@pytest.mark.skipif(not libero_available(), reason="needs the real LIBERO (optional extra)")
def test_real_libero_envs_interleaved_render_what_each_renders_alone():
    """Two LIBERO envs stepped in turn, with a tabletop renderer created and closed between
    them, give the frames each gives alone (each makes its own GL context current)."""
    from sa_moe.plugins.envs.tabletop import TabletopEnv

    rng = np.random.default_rng(0)
    actions = [np.r_[rng.uniform(-0.5, 0.5, 6), -1.0] for _ in range(3)]

    def frames(env, acts):
        out = [env.reset(seed=1)[0]["agentview_image"].copy()]
        out += [env.step(a)[0]["agentview_image"].copy() for a in acts]
        return out

    alone = {}
    for suite in ("spatial", "goal"):
        env = LiberoEnv(suite=suite, task=0, image_size=64)
        alone[suite] = frames(env, actions)
        env.close()
    a = LiberoEnv(suite="spatial", task=0, image_size=64)
    b = LiberoEnv(suite="goal", task=0, image_size=64)
    got = {"spatial": [a.reset(seed=1)[0]["agentview_image"].copy()],
           "goal": [b.reset(seed=1)[0]["agentview_image"].copy()]}  # fmt: skip
    for k, act in enumerate(actions):
        got["spatial"].append(a.step(act)[0]["agentview_image"].copy())
        if k == 1:
            TabletopEnv(suite="object", task=0, image_size=32).close()
        got["goal"].append(b.step(act)[0]["agentview_image"].copy())
    a.close()
    b.close()
    assert not np.array_equal(alone["spatial"][0], alone["goal"][0])
    for suite in alone:
        for k, (x, y) in enumerate(zip(alone[suite], got[suite], strict=True)):
            np.testing.assert_array_equal(x, y, err_msg=f"{suite} frame {k}")


@pytest.mark.libero
@pytest.mark.skipif(not libero_available(), reason="needs the real LIBERO (optional extra)")
def test_real_libero_reset_is_a_function_of_the_seed():
    """LIBERO's hard reset places fixtures with the global RNG: the adapter seeds it per
    (suite, task, initial state), so a reset shows the same scene whatever ran before, and the
    caller's RNG is left as it was."""
    import random

    env = LiberoEnv(suite="goal", task=0, image_size=64)
    first = env.reset(seed=1)[0]["agentview_image"].copy()
    np.random.seed(123)
    before = np.random.get_state()[1].copy(), random.getstate()
    again = env.reset(seed=1)[0]["agentview_image"].copy()
    assert (np.random.get_state()[1] == before[0]).all() and random.getstate() == before[1]
    other = env.reset(seed=2)[0]["agentview_image"].copy()
    env.close()
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)


def test_suites_by_either_name_with_did_you_mean():
    from sa_moe.plugins.envs.libero_adapter import check_suite

    assert check_suite("goal") == "goal" and check_suite("libero_10") == "long"
    with pytest.raises(EnvError, match=r"unknown suite 'sptial'; did you mean 'spatial'\?"):
        check_suite("sptial")
    with pytest.raises(EnvError, match=r"did you mean 'long'\?"):
        check_suite("libero_11")


def test_reset_loads_the_initial_state_it_is_given(monkeypatch):
    from sa_moe.plugins.envs.libero_adapter import libero_task
    from tests.robustness import fake_libero

    fake_libero.install(monkeypatch)
    info = libero_task("libero_goal", 3)
    assert (info.suite, info.name, info.init_states, info.max_steps) == (
        "goal", "libero_goal_task_3", 50, 300)  # fmt: skip
    env = LiberoEnv(suite="goal", task=3, image_size=8)
    assert env.instruction == info.language
    _, info0 = env.reset(seed=57)  # the seed picks state 57 % 50
    _, info1 = env.reset(seed=57, options={"init_state": 4})
    assert (info0["init_state"], info1["init_state"]) == (7, 4)
    assert [s for _, s in fake_libero.LOADED] == [7, 4]
    with pytest.raises(EnvError, match=r"init_state 50 out of range for goal/libero_goal_task_3"):
        env.reset(seed=0, options={"init_state": 50})
    env.close()
