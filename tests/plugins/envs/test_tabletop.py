"""The LIBERO-like MuJoCo tabletop: suites, conventions, scripted experts, predicates, episodes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sa_moe.plugins.envs.base import EnvError, Episode
from sa_moe.plugins.envs.tabletop import (
    MAX_STEPS,
    NUM_INIT_STATES,
    SUITES,
    TASKS,
    GoalSyntaxError,
    TabletopEnv,
    parse_goal,
)
from sa_moe.plugins.envs.tabletop.env import mujoco  # imported after MUJOCO_GL is set
from sa_moe.plugins.envs.tabletop.suites import initial_layout

ALL_TASKS = [(s, t.index) for s in SUITES for t in TASKS[s]]


@pytest.fixture(scope="module")
def rendered_env():
    env = TabletopEnv(suite="spatial", task=0, image_size=64)
    yield env
    env.close()


# ----------------------------------------------------------------------------- suites & language


def test_four_suites_with_libero_step_limits_and_paraphrases():
    assert SUITES == ("spatial", "object", "goal", "long")
    assert MAX_STEPS == {"spatial": 220, "object": 280, "goal": 300, "long": 520}
    assert NUM_INIT_STATES == 50
    for suite in SUITES:
        assert len(TASKS[suite]) >= 10
        names = [t.name for t in TASKS[suite]]
        assert len(set(names)) == len(names)
        for t in TASKS[suite]:
            assert len(set(t.instructions)) >= 3
            assert str(parse_goal(str(t.goal))) == str(t.goal)
    # spatial: same objects, different layouts; goal: same scene, different goals
    assert len({tuple(sorted(t.objects.items())) for t in TASKS["spatial"]}) == 1
    assert len({t.goal_text for t in TASKS["spatial"]}) == 1
    assert len({tuple(sorted(t.objects.items())) for t in TASKS["goal"]}) == 1
    assert len({t.goal_text for t in TASKS["goal"]}) == len(TASKS["goal"])
    # object: a different target object per task; long: two goal terms per task
    assert len({t.goal.terms[0].args[0] for t in TASKS["object"]}) == len(TASKS["object"])
    assert all(len(t.goal.terms) == 2 for t in TASKS["long"])


def test_goal_parser_round_trip_and_errors():
    g = parse_goal("(And (In black_bowl_1 cabinet_drawer) (Close cabinet_drawer))")
    assert [(t.op, t.args) for t in g.terms] == [
        ("In", ("black_bowl_1", "cabinet_drawer")),
        ("Close", ("cabinet_drawer",)),
    ]
    assert g.objects() == {"black_bowl_1", "cabinet_drawer"}
    assert parse_goal("(TurnOn stove)").terms[0].op == "TurnOn"
    with pytest.raises(GoalSyntaxError, match="unknown predicate 'Under'"):
        parse_goal("(And (Under a b))")
    with pytest.raises(GoalSyntaxError, match="On takes 2"):
        parse_goal("(And (On a))")
    with pytest.raises(GoalSyntaxError, match="unbalanced"):
        parse_goal("(And (On a b)")


def test_fifty_distinct_initial_states_per_task():
    for suite, idx in [("spatial", 4), ("object", 3), ("goal", 0), ("long", 9)]:
        spec = TASKS[suite][idx]
        layouts = [initial_layout(spec, s) for s in range(NUM_INIT_STATES)]
        keys = {tuple(round(p.x, 6) for p in lay.poses.values() if p.on is None) for lay in layouts}
        assert len(keys) == NUM_INIT_STATES
        assert initial_layout(spec, 7).poses == layouts[7].poses


def test_unknown_suite_task_and_camera_are_clear_errors():
    with pytest.raises(EnvError, match="unknown suite 'libero_90'.*spatial, object, goal, long"):
        TabletopEnv(suite="libero_90", task=0, image_size=None)
    with pytest.raises(EnvError, match=r"out of range.*\(0\.\.9\)"):
        TabletopEnv(suite="goal", task=10, image_size=None)
    with pytest.raises(EnvError, match="no task 'fly'"):
        TabletopEnv(suite="goal", task="fly", image_size=None)
    with pytest.raises(EnvError, match="unknown camera"):
        TabletopEnv(suite="goal", task=0, image_size=64, cameras=("frontview",))


# ----------------------------------------------------------------------------- conventions


def test_action_convention_libero_delta_scaling():
    env = TabletopEnv(suite="goal", task=0, image_size=None)
    obs, _ = env.reset(seed=0)
    p0 = obs["robot0_eef_pos"].copy()
    obs, *_ = env.step([1.0, 0, 0, 0, 0, 0, -1])
    np.testing.assert_allclose(obs["robot0_eef_pos"] - p0, [0.05, 0, 0], atol=1e-9)
    obs, *_ = env.step([0, -2.0, 0.5, 0, 0, 0, -1])  # clipped to -1
    np.testing.assert_allclose(obs["robot0_eef_pos"] - p0, [0.05, -0.05, 0.025], atol=1e-9)
    obs, *_ = env.step([0, 0, 0, 0, 0, 1.0, -1])  # +0.5 rad about z
    x, y, z, w = obs["robot0_eef_quat"]
    assert math.isclose(2 * math.atan2(z, w), 0.5, abs_tol=1e-9)
    assert abs(x) < 1e-12 and abs(y) < 1e-12
    for _ in range(20):  # the workspace keeps the pads above the table
        obs, *_ = env.step([0, 0, -1, 0, 0, 0, -1])
    assert math.isclose(obs["robot0_eef_pos"][2], 0.021)
    # gripper: -1 open (fingers at 0.06 m), +1 closed (near 0), LIBERO-style (left, -right)
    np.testing.assert_allclose(obs["robot0_gripper_qpos"], [0.06, -0.06], atol=2e-3)
    for _ in range(5):  # the fingers close in about 0.2 s
        obs, *_ = env.step([0, 0, 1, 0, 0, 0, 1])
    assert np.all(np.abs(obs["robot0_gripper_qpos"]) < 5e-3)
    assert set(obs) == {
        "robot0_eef_pos",
        "robot0_eef_quat",
        "robot0_gripper_qpos",
        "robot0_gripper_qvel",
        "robot0_gripper_force_torque",
    }
    env.close()


def test_bad_actions_raise_clear_errors():
    env = TabletopEnv(suite="spatial", task=0, image_size=None)
    with pytest.raises(EnvError, match="reset"):
        env.step(np.zeros(7))
    env.reset(seed=0)
    with pytest.raises(EnvError, match=r"shape \(7,\).*got \(6,\)"):
        env.step(np.zeros(6))
    with pytest.raises(EnvError, match=r"got \(2, 7\)"):
        env.step(np.zeros((2, 7)))
    with pytest.raises(EnvError, match="NaN or inf"):
        env.step([0, 0, np.nan, 0, 0, 0, 1])
    with pytest.raises(EnvError, match="NaN or inf"):
        env.step([0, 0, 0, 0, 0, np.inf, 1])
    env.close()
    with pytest.raises(EnvError, match="closed"):
        env.reset(seed=0)


def test_images_have_the_right_shape_and_are_not_blank(rendered_env):
    obs, _ = rendered_env.reset(seed=0)
    front, wrist = obs["agentview_image"], obs["robot0_eye_in_hand_image"]
    for img in (front, wrist):
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8
        assert img.std() > 15.0  # a scene, not a flat colour
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20
    assert not np.array_equal(front, wrist)
    # the wrist camera moves with the gripper, the front camera sees the gripper move
    obs2, *_ = rendered_env.step([1, 1, -1, 0, 0, 0, -1])
    assert np.abs(obs2["robot0_eye_in_hand_image"].astype(int) - wrist).mean() > 3.0
    assert np.abs(obs2["agentview_image"].astype(int) - front).mean() > 0.2


def test_image_size_none_is_state_only():
    env = TabletopEnv(suite="spatial", task=0, image_size=None)
    assert env._renderer is None and env.cameras == ()
    obs, _ = env.reset(seed=0)
    assert not any(k.endswith("_image") for k in obs)
    env.close()
    env = TabletopEnv(suite="spatial", task=0, image_size=64, cameras=())
    assert env._renderer is None
    env.close()


def test_same_seed_gives_identical_observations(rendered_env):
    a, _ = rendered_env.reset(seed=5)
    acts = np.random.default_rng(0).uniform(-1, 1, size=(15, 7))
    traj_a = [rendered_env.step(x)[0] for x in acts]
    b, _ = rendered_env.reset(seed=5)
    traj_b = [rendered_env.step(x)[0] for x in acts]
    for oa, ob in zip([a, *traj_a], [b, *traj_b], strict=True):
        assert oa.keys() == ob.keys()
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k], err_msg=k)
    c, _ = rendered_env.reset(seed=6)
    assert not np.array_equal(c["agentview_image"], a["agentview_image"])


# ----------------------------------------------------------------------------- experts


@pytest.mark.parametrize(("suite", "task"), ALL_TASKS)
def test_scripted_demonstrator_solves_every_task(suite, task):
    env = TabletopEnv(suite=suite, task=task, image_size=None)
    for seed in (0, 1, 2):
        ep = env.record(seed=seed)
        assert ep.success, (suite, task, seed, ep.info["final_facts"])
        assert ep.steps < MAX_STEPS[suite]
        assert env.goal.holds(env)
    env.close()


def test_random_policy_almost_never_succeeds():
    rng = np.random.default_rng(0)
    wins, episodes = 0, 0
    for suite, task in ALL_TASKS[::2]:
        env = TabletopEnv(suite=suite, task=task, image_size=None)
        ep = env.record(policy=lambda obs: rng.uniform(-1, 1, size=7), seed=0)
        wins += ep.success
        episodes += 1
        env.close()
    assert episodes == 20
    assert wins <= 1, f"a random policy solved {wins}/{episodes} tasks"


def test_expert_at_10hz_action_repeat():
    env = TabletopEnv(suite="long", task=3, image_size=None)
    ep = env.record(seed=3, action_repeat=2)
    assert ep.success and ep.control_hz == 10.0
    assert ep.info["control_steps"] <= 2 * ep.steps
    env.close()


# ----------------------------------------------------------------------------- episodes & facts


def test_record_episode_frames_actions_states_and_facts():
    env = TabletopEnv(suite="spatial", task=4, image_size=32)  # bowl starts in the drawer
    ep = env.record(seed=0)
    assert isinstance(ep, Episode) and ep.success and ep.env == "tabletop"
    assert ep.task == "spatial/in_drawer" and ep.instruction == env.instruction
    t = ep.steps
    assert ep.frames["agentview"].shape == (t, 32, 32, 3)
    assert ep.frames["robot0_eye_in_hand"].shape == (t, 32, 32, 3)
    assert ep.actions.shape == (t, 7) and np.all(np.abs(ep.actions) <= 1.0)
    assert len(ep.states) == len(ep.facts) == t and ep.control_hz == 20.0
    bowl = [f["black_bowl_1"] for f in ep.facts]
    held = [f["holding"] for f in ep.facts]
    assert bowl[0] == "in the drawer" and held[0] == "nothing"
    assert "in the gripper" in bowl
    assert held[bowl.index("in the gripper")] == "the black bowl"
    assert ep.info["final_facts"]["black_bowl_1"] == "on the plate"
    assert ep.facts[0]["black_bowl_2"] == "on the table"
    assert ep.facts[0]["drawer"] == "open" and ep.facts[0]["stove"] == "off"
    # privileged states follow the episode
    np.testing.assert_allclose(ep.states[0]["eef_pos"], [0.0, 0.02, 0.25])
    assert ep.states[bowl.index("in the gripper")]["held"] == "black_bowl_1"
    assert env.state()["held"] is None  # released on the plate
    env.close()


def test_long_task_progress_facts_track_both_terms():
    env = TabletopEnv(suite="long", task=3, image_size=None)  # bowl in drawer, then close it
    ep = env.record(seed=1)
    assert ep.success
    done = [f["done"] for f in ep.facts]
    assert done[0] == "nothing yet"
    assert "(In black_bowl_1 cabinet_drawer)" in done
    assert ep.facts[0]["drawer"] == "open" and ep.info["final_facts"]["drawer"] == "closed"
    assert ep.info["final_facts"]["black_bowl_1"] == "in the drawer"
    env.close()


def test_predicates_on_hand_placed_states():
    env = TabletopEnv(suite="goal", task=6, image_size=None)
    env.reset(seed=0)
    d = env.data
    bowl, cheese = env._qadr["black_bowl_1"], env._qadr["cream_cheese"]
    plate = env.body_pos("plate")

    def put(adr, xyz):
        d.qpos[adr : adr + 3] = xyz
        d.qpos[adr + 3 : adr + 7] = (1, 0, 0, 0)
        d.qvel[:] = 0
        mujoco.mj_forward(env.model, d)

    put(bowl, (plate[0], plate[1], 0.0125))
    assert env.is_on("black_bowl_1", "plate")
    put(bowl, (plate[0] + 0.2, plate[1], 0.0125))  # off the plate's area
    assert not env.is_on("black_bowl_1", "plate")
    put(bowl, (plate[0], plate[1], 0.05))  # above it, not resting on it
    assert not env.is_on("black_bowl_1", "plate")
    put(bowl, (0.0, -0.15, 0.0))
    put(cheese, (0.0, -0.15, 0.0085))
    assert env.is_in("cream_cheese", "black_bowl_1")
    assert env.location("cream_cheese") == "in the black bowl"
    put(cheese, (0.0, -0.15, 0.06))
    assert not env.is_in("cream_cheese", "black_bowl_1")
    assert env.is_closed("cabinet_drawer") and env.is_turned_off("stove")
    d.qpos[env._drawer_q] = 0.12
    d.qpos[env._knob_q] = 1.0
    assert env.is_open("cabinet_drawer") and env.is_turned_on("stove")
    with pytest.raises(EnvError, match="unknown object 'banana'"):
        env.is_on("banana", "plate")
    env.close()


# ----------------------------------------------------------------------------- registry


def test_registered_as_env_plugin_and_made_by_name():
    from sa_moe.plugins.envs import make
    from sa_moe.registry import available, lookup

    assert "tabletop" in available("env")
    assert lookup("env", "tabletop") is TabletopEnv
    env = make("tabletop", suite="object", task=2, image_size=None)
    assert isinstance(env, TabletopEnv) and env.instruction.startswith("pick up the salad")
    env.close()


# ----------------------------------------------------------------------------- slow sweep


@pytest.mark.slow
@pytest.mark.parametrize(("suite", "task"), ALL_TASKS)
def test_scripted_demonstrator_full_sweep(suite, task):
    env = TabletopEnv(suite=suite, task=task, image_size=None)
    wins = sum(env.record(seed=s).success for s in range(NUM_INIT_STATES))
    env.close()
    assert wins >= 45, f"{suite}/{task}: {wins}/50"


def test_rendering_does_not_change_the_simulation():
    """The state-only sweep stands for the rendered one: identical actions and states."""
    a = TabletopEnv(suite="long", task=2, image_size=None)
    b = TabletopEnv(suite="long", task=2, image_size=32)
    ea, eb = a.record(seed=4), b.record(seed=4)
    np.testing.assert_array_equal(ea.actions, eb.actions)
    np.testing.assert_array_equal(ea.states[-1]["eef_pos"], eb.states[-1]["eef_pos"])
    assert ea.facts == eb.facts and ea.success and eb.success
    a.close()
    b.close()


def test_context_grounded_questions_follow_the_episode():
    env = TabletopEnv(suite="goal", task=3, image_size=None)  # open the drawer, bowl inside
    ep = env.record(seed=2)
    assert ep.success
    first = dict(env.questions(ep.facts[0]))
    assert first["where is the black bowl now?"] == "on the table"
    assert first["what are you holding?"] == "nothing"
    assert first["is the drawer open?"] == "no" and first["is the stove on?"] == "no"
    held = [dict(env.questions(f))["what are you holding?"] for f in ep.facts]
    assert "the drawer" in held and "the black bowl" in held
    assert held.index("the drawer") < held.index("the black bowl")
    last = dict(env.questions())
    assert last["where is the black bowl now?"] == "in the drawer"
    assert last["is the drawer open?"] == "yes"
    # two black bowls in the spatial scene: no ambiguous "where is the black bowl" question
    sp = TabletopEnv(suite="spatial", task=0, image_size=None)
    sp.reset(seed=0)
    qs = [q for q, _ in sp.questions()]
    assert "where is the black bowl now?" not in qs and "where is the plate now?" not in qs
    assert "where is the ramekin now?" in qs
    env.close()
    sp.close()


# ----------------------------------------------------------------------------- the 7-DoF arm


def test_arm_ik_tracks_the_libero_delta_convention():
    env = TabletopEnv(suite="goal", task=0, image_size=None, robot="arm")
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs["robot0_eef_pos"], [0.0, 0.02, 0.25], atol=1e-4)
    np.testing.assert_allclose(obs["robot0_eef_quat"], [0, 0, 0, 1], atol=1e-4)
    q = obs["robot0_joint_pos"]
    assert q.shape == (7,)
    lo, hi = env._arm_range[:, 0], env._arm_range[:, 1]
    assert np.all(q >= lo) and np.all(q <= hi)
    p0 = obs["robot0_eef_pos"]
    obs, *_ = env.step([1, 0, -0.5, 0, 0, 0, -1])
    np.testing.assert_allclose(obs["robot0_eef_pos"] - p0, [0.05, 0, -0.025], atol=2e-4)
    obs, *_ = env.step([0, 0, 0, 0, 0, 1, -1])
    x, y, z, w = obs["robot0_eef_quat"]
    assert abs(2 * math.atan2(z, w) - 0.5) < 2e-3
    assert not np.allclose(obs["robot0_joint_pos"], q)
    with pytest.raises(EnvError, match="unknown robot 'ur5'.*gripper, arm"):
        TabletopEnv(suite="goal", task=0, image_size=None, robot="ur5")
    env.close()


@pytest.mark.parametrize(
    ("suite", "task"), [("spatial", 4), ("object", 2), ("goal", 7), ("long", 3), ("long", 7)]
)
def test_scripted_demonstrator_with_the_arm(suite, task):
    env = TabletopEnv(suite=suite, task=task, image_size=None, robot="arm")
    for seed in (0, 1):
        ep = env.record(seed=seed)
        assert ep.success, (suite, task, seed, ep.info["final_facts"])
    env.close()


def test_arm_is_rendered_in_the_front_view():
    a = TabletopEnv(suite="goal", task=0, image_size=48)
    b = TabletopEnv(suite="goal", task=0, image_size=48, robot="arm")
    ia = a.reset(seed=0)[0]["agentview_image"].astype(int)
    ib = b.reset(seed=0)[0]["agentview_image"].astype(int)
    assert np.abs(ia - ib).mean() > 1.0  # the arm (pedestal, wrist) is in view
    a.close()
    b.close()


@pytest.mark.slow
@pytest.mark.parametrize(("suite", "task"), ALL_TASKS)
def test_scripted_demonstrator_full_sweep_with_the_arm(suite, task):
    env = TabletopEnv(suite=suite, task=task, image_size=None, robot="arm")
    wins = sum(env.record(seed=s).success for s in range(NUM_INIT_STATES))
    env.close()
    assert wins >= 45, f"arm {suite}/{task}: {wins}/50"


# ----------------------------------------------------------------------------- headless GL


def _run(code: str, **env_over: str | None):
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env.update({k: v for k, v in env_over.items() if v is not None})
    return subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )


def test_renders_headless_even_if_mujoco_was_imported_first():
    # mujoco imported before MUJOCO_GL is set picks GLFW (needs a display); we switch to EGL
    r = _run(
        "import mujoco\n"
        "from sa_moe.plugins.envs.tabletop import TabletopEnv\n"
        "e = TabletopEnv(suite='goal', task=0, image_size=32)\n"
        "o, _ = e.reset(seed=0)\n"
        "print(o['agentview_image'].shape, o['agentview_image'].std() > 10)\n"
        "e.close()\n"
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "(32, 32, 3) True" in r.stdout


def test_missing_osmesa_is_a_clear_error():
    """MUJOCO_GL=osmesa without libOSMesa: a clear EnvError naming the backend and the fix.

    mujoco 3.x fails when it is imported, 4.x when the renderer is created; the test asserts the
    error a user sees, whichever of the two moments the installed mujoco reports it at.
    """
    import ctypes.util

    if ctypes.util.find_library("OSMesa"):
        pytest.skip("OSMesa is installed here")
    r = _run(
        "from sa_moe.plugins.envs.tabletop import TabletopEnv\n"
        "TabletopEnv(suite='goal', task=0, image_size=32)\n",
        MUJOCO_GL="osmesa",
    )
    assert r.returncode != 0
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("sa_moe.plugins.envs.base.EnvError: tabletop:"), last
    assert "osmesa" in last.lower() and "apt-get install libosmesa6" in last
    assert "image_size=None" in last or "unset MUJOCO_GL" in last


def test_gripper_force_torque_reads_contact_during_a_grasp():
    """robot0_gripper_force_torque: [substeps, 6] float32 per step; zero in free air, about 2 N
    of vertical contact force while the scripted expert holds the bowl (the held body is carried
    kinematically and the pads' opposite squeeze forces cancel in the sum)."""
    from sa_moe.plugins.envs.tabletop.env import FORCE_TORQUE_KEY

    env = TabletopEnv(suite="spatial", task=0, image_size=None)
    obs, _ = env.reset(seed=0)
    assert obs[FORCE_TORQUE_KEY].shape == (5, 6) and obs[FORCE_TORQUE_KEY].dtype == np.float32
    assert env.observation_rates == {FORCE_TORQUE_KEY: 100.0}
    policy = env.scripted_demonstrator()
    peak_free, peak_held = 0.0, 0.0
    for _ in range(200):
        obs, _, done, trunc, info = env.step(policy(obs))
        mag = float(np.abs(obs[FORCE_TORQUE_KEY]).max())
        if info["held"] is None and env.tcp_pos()[2] > 0.15:
            peak_free = max(peak_free, mag)
        if info["held"] is not None:
            peak_held = max(peak_held, mag)
        if done or trunc:
            break
    env.close()
    assert peak_free == 0.0
    assert 0.5 < peak_held < 50.0


def test_goal_and_long_task_indices_follow_libero_where_the_task_exists():
    from sa_moe.plugins.envs.tabletop.suites import TASKS

    libero_goal = {0: "open_drawer", 1: "bowl_on_stove", 2: "wine_on_cabinet",
                   3: "open_drawer_bowl_inside", 4: "bowl_on_cabinet", 6: "cheese_in_bowl",
                   7: "turn_on_stove", 8: "bowl_on_plate"}  # fmt: skip
    libero_10 = {0: "soup_sauce_basket", 1: "cheese_butter_basket", 3: "bowl_in_drawer_close"}
    for suite, want in (("goal", libero_goal), ("long", libero_10)):
        tasks = TASKS[suite]
        assert [t.index for t in tasks] == list(range(10))
        assert {i: tasks[i].name for i in want} == want
    # reordering kept every task's initial states: they are seeded by the task, not its slot
    env = TabletopEnv(suite="long", task="bowl_in_drawer_close", image_size=None)
    assert env.spec.index == 3 and env.spec.state_key == 0
    env.close()
