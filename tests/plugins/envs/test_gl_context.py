"""Several renderers in one process: each env draws with its own GL context, so frames never
show another env's scene (finding 6 of the reliability issue)."""

from __future__ import annotations

import numpy as np
import pytest

from sa_moe.plugins.envs.base import EnvError
from sa_moe.plugins.envs.libero_adapter import LiberoEnv
from tests.robustness import fake_libero


def test_libero_makes_its_own_context_current_before_every_render(monkeypatch):
    fake_libero.install(monkeypatch)
    a = LiberoEnv(suite="spatial", task=0, image_size=8)
    mine_a = a._env.sim._render_context_offscreen.gl_ctx.number
    a.reset(seed=0)
    b = LiberoEnv(suite="goal", task=1, image_size=8)  # a second renderer, now current
    mine_b = b._env.sim._render_context_offscreen.gl_ctx.number
    obs_b, _ = b.reset(seed=3)
    frames = []
    for _ in range(3):  # interleaved, as two envs of one evaluation process would step
        frames.append((a.step(np.zeros(7))[0], b.step(np.zeros(7))[0]))
    other = LiberoEnv(suite="spatial", task=2, image_size=8)  # another one made and closed
    other.close()
    frames.append((a.step(np.zeros(7))[0], b.step(np.zeros(7))[0]))
    assert mine_a != mine_b
    assert (obs_b["agentview_image"] == mine_b).all()
    for fa, fb in frames:
        assert (fa["agentview_image"] == mine_a).all() and (fb["agentview_image"] == mine_b).all()
    a.close()
    b.close()


def _run(env, actions):
    obs, _ = env.reset(seed=1)
    frames = [obs["agentview_image"].copy()]
    for act in actions:
        frames.append(env.step(act)[0]["agentview_image"].copy())
    return frames


def test_two_tabletop_envs_interleaved_render_what_each_renders_alone():
    from sa_moe.plugins.envs.tabletop import TabletopEnv

    try:
        probe = TabletopEnv(suite="spatial", task=0, image_size=32)
    except EnvError as e:
        pytest.skip(f"no headless GL here: {e}")
    probe.close()
    rng = np.random.default_rng(0)
    actions = [np.r_[rng.uniform(-1, 1, 6), 1.0] for _ in range(4)]
    alone = {}
    for suite in ("spatial", "goal"):
        env = TabletopEnv(suite=suite, task=0, image_size=32)
        alone[suite] = _run(env, actions)
        env.close()
    a = TabletopEnv(suite="spatial", task=0, image_size=32)
    b = TabletopEnv(suite="goal", task=0, image_size=32)
    got = {"spatial": [a.reset(seed=1)[0]["agentview_image"].copy()],
           "goal": [b.reset(seed=1)[0]["agentview_image"].copy()]}  # fmt: skip
    for k, act in enumerate(actions):
        got["spatial"].append(a.step(act)[0]["agentview_image"].copy())
        if k == 1:  # a third renderer created and closed between two renders
            TabletopEnv(suite="object", task=0, image_size=32).close()
        got["goal"].append(b.step(act)[0]["agentview_image"].copy())
    a.close()
    b.close()
    assert not np.array_equal(alone["spatial"][0], alone["goal"][0])  # two different scenes
    for suite in alone:
        for k, (x, y) in enumerate(zip(alone[suite], got[suite], strict=True)):
            np.testing.assert_array_equal(x, y, err_msg=f"{suite} frame {k}")
