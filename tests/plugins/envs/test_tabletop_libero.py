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
