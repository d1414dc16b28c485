"""The CALVIN-like play table: experts, oracle, chains, observations, determinism, errors."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation

from sa_moe.plugins.envs.base import EnvError
from sa_moe.plugins.envs.playtable import TASK_NAMES, TASKS, PlayTableEnv, evaluate_chains
from sa_moe.plugins.envs.playtable import tasks as T
from sa_moe.plugins.envs.playtable.defective import _state_motions
from sa_moe.plugins.envs.playtable.scene import BLOCKS

NOOP = np.array([0, 0, 0, 0, 0, 0, 1.0])


@pytest.fixture(scope="module")
def env():
    e = PlayTableEnv(task="open_drawer", cameras=())
    yield e
    e.close()


def run_expert(env: PlayTableEnv, task: str, seed: int) -> tuple[bool, int]:
    obs, info = env.reset(seed=seed, options={"task": task})
    assert not info["success"], f"{task} seed {seed}: already solved at reset"
    expert = env.scripted_demonstrator()
    for step in range(1, env.max_steps + 1):
        obs, reward, terminated, truncated, info = env.step(expert(obs))
        if terminated or truncated:
            return bool(info["success"]), step
    return False, env.max_steps


# ---------------------------------------------------------------------------------- experts
def test_calvin_task_set():
    assert len(TASKS) == 34
    assert TASKS["open_drawer"].instruction == "pull the handle to open the drawer"
    assert TASKS["turn_on_led"].instruction == "press the button to turn on the led light"
    assert TASKS["push_into_drawer"].category == 9
    assert {t.category for t in TASKS.values()} == set(range(1, 12))


@pytest.mark.parametrize("task", TASK_NAMES)
def test_scripted_demonstrator_solves_every_task(env, task):
    for seed in (0, 1):
        ok, steps = run_expert(env, task, seed)
        assert ok, f"{task} seed {seed}: expert failed within {steps} steps"
        assert steps < 200  # well inside CALVIN's 360


def test_pushed_block_slides_free_of_the_fingers(env):
    # a chain may follow a push with push_into_drawer, whose oracle needs the robot off the block
    for task in ("push_red_block_right", "push_pink_block_left"):
        ok, _ = run_expert(env, task, 3)
        assert ok
        block = task.split("_")[1]
        assert env.ids.gripper not in {c[0] for c in env.contacts(env.ids.blocks[block])}


def test_grasped_start_state_holds_exactly_one_block(env):
    env.reset(seed=4, options={"task": "stack_block"})
    held = [
        b for b, u in env.ids.blocks.items() if env.ids.gripper in {c[0] for c in env.contacts(u)}
    ]
    assert len(held) == 1
    assert env.facts()["holding"] == f"the {held[0]} block"
    assert env.robot_obs()[14] == -1.0  # gripper closed


def test_random_policy_almost_never_succeeds(env):
    rng = np.random.default_rng(0)
    wins = 0
    tasks = (
        "open_drawer",
        "lift_red_block_table",
        "move_slider_left",
        "turn_on_led",
        "push_blue_block_right",
        "rotate_pink_block_left",
    )
    for i, task in enumerate(tasks):
        env.reset(seed=100 + i, options={"task": task})
        for _ in range(env.max_steps):
            *_, terminated, truncated, info = env.step(rng.uniform(-1, 1, 7))
            if terminated or truncated:
                break
        wins += info["success"]
    assert wins <= 1


# ---------------------------------------------------------------------------------- chains
def test_chain_evaluator_expert_scores_five_and_noop_zero():
    res = evaluate_chains(lambda e: e.scripted_demonstrator(), 4, seed=0, cameras=())
    assert res.avg_len == 5.0
    assert res.success_rates == [1.0] * 5
    assert all(len(seq) == 5 and done == 5 for _, seq, done in res.chains)
    noop = evaluate_chains(lambda e: lambda obs: NOOP, 3, seed=0, cameras=())
    assert noop.avg_len == 0.0
    assert noop.success_rates == [0.0] * 5
    assert (
        sum(n for _, n in noop.task_success.values()) == 3
    )  # each chain stopped at its first task


def test_chain_sampling_follows_calvin():
    starts = T.initial_states()
    assert len(starts) == 192  # CALVIN's start-state filter
    chains = T.sample_chains(300, seed=7)
    assert chains == T.sample_chains(300, seed=7)
    for state, seq in chains:
        assert state in starts and state["grasped"] == 0
        assert T.check_sequence(state, list(seq))
        assert len({TASKS[t].category for t in seq}) == 5
    # infeasible: place without a grasped block; a repeated category
    s = starts[0]
    assert not T.check_sequence(s, ["place_in_drawer"])
    assert not T.check_sequence({**s, "drawer": "closed"}, ["open_drawer", "close_drawer"])


# ---------------------------------------------------------------------------------- oracle
def _snap(
    pos=(0, 0, 0.025),
    orn=(0, 0, 0, 1),
    contacts=frozenset({(0, -1)}),
    robot=frozenset(),
    doors=(0.0, 0.0),
):
    blocks = {
        b: {
            "uid": 2 + i,
            "pos": np.array([0.3 * i, 0, 0.025]),
            "orn": np.array([0, 0, 0, 1.0]),
            "lin_vel": np.zeros(3),
            "ang_vel": np.zeros(3),
            "contacts": {(0, -1)},
        }
        for i, b in enumerate(BLOCKS)
    }
    blocks["red"].update(
        pos=np.array(pos, dtype=float), orn=np.array(orn, dtype=float), contacts=set(contacts)
    )
    return {
        "robot": {"uid": 1, "contacts": set(robot)},
        "table": {"uid": 0, "links": {"base_link": -1, "plank_link": 0, "drawer_link": 1}},
        "blocks": blocks,
        "doors": {"base__slide": doors[0], "base__drawer": doors[1]},
        "lights": {"lightbulb": 0, "led": 0},
    }


def test_oracle_thresholds_match_calvin():
    start = _snap()
    yaw = lambda d: Rotation.from_euler("z", d, degrees=True).as_quat()  # noqa: E731
    assert TASKS["rotate_red_block_left"].check(start, _snap(orn=yaw(61)))
    assert not TASKS["rotate_red_block_left"].check(start, _snap(orn=yaw(59)))
    assert not TASKS["rotate_red_block_right"].check(start, _snap(orn=yaw(61)))
    assert TASKS["rotate_red_block_right"].check(start, _snap(orn=yaw(-90)))
    tilted = (
        Rotation.from_euler("x", 35, degrees=True) * Rotation.from_euler("z", 90, degrees=True)
    ).as_quat()
    assert not TASKS["rotate_red_block_left"].check(start, _snap(orn=tilted))
    held_only = frozenset({(1, -1)})
    assert not TASKS["rotate_red_block_left"].check(start, _snap(orn=yaw(90), contacts=held_only))
    assert TASKS["push_red_block_right"].check(start, _snap(pos=(0.11, 0, 0.025)))
    assert not TASKS["push_red_block_right"].check(start, _snap(pos=(0.09, 0, 0.025)))
    assert not TASKS["push_red_block_right"].check(
        start, _snap(pos=(0.11, 0, 0.025), contacts=held_only)
    )
    assert TASKS["lift_red_block_table"].check(start, _snap(pos=(0, 0, 0.08), contacts=held_only))
    assert not TASKS["lift_red_block_table"].check(
        start, _snap(pos=(0, 0, 0.07), contacts=held_only)
    )
    assert not TASKS["lift_red_block_slider"].check(
        start, _snap(pos=(0, 0, 0.08), contacts=held_only)
    )
    assert TASKS["open_drawer"].check(start, _snap(doors=(0, 0.13)))
    assert not TASKS["open_drawer"].check(start, _snap(doors=(0, 0.11)))
    assert TASKS["move_slider_left"].check(start, _snap(doors=(0.16, 0)))
    assert TASKS["move_slider_right"].check(_snap(doors=(0.29, 0)), _snap(doors=(0.13, 0)))
    held = _snap(pos=(0, 0, 0.1), contacts=held_only, robot={(2, -1)})
    assert TASKS["place_in_drawer"].check(held, _snap(pos=(0, -0.3, -0.1), contacts={(0, 1)}))
    assert not TASKS["place_in_drawer"].check(
        held, _snap(pos=(0, -0.3, -0.1), contacts={(0, 1)}, robot={(2, -1)})
    )
    assert TASKS["place_in_slider"].check(held, _snap(pos=(0, 0.3, 0.075), contacts={(0, 0)}))
    on_blue = _snap(contacts={(3, -1)})
    assert TASKS["stack_block"].check(held, on_blue) and TASKS["unstack_block"].check(on_blue, held)
    assert TASKS["push_into_drawer"].check(start, _snap(pos=(0, -0.3, -0.1), contacts={(0, 1)}))
    assert not TASKS["push_into_drawer"].check(
        _snap(robot={(2, -1)}, contacts={(0, -1), (1, 0)}), _snap(contacts={(0, 1)})
    )


# ---------------------------------------------------------------------------------- observations
def test_images_have_calvin_sizes_and_content():
    e = PlayTableEnv(task="open_drawer")
    try:
        obs, _ = e.reset(seed=0)
        assert obs["rgb_static"].shape == (200, 200, 3) and obs["rgb_static"].dtype == np.uint8
        assert obs["rgb_gripper"].shape == (84, 84, 3)
        for cam in ("rgb_static", "rgb_gripper"):
            img = obs[cam].astype(float)
            assert img.std() > 15, f"{cam} looks blank"
            assert len(np.unique(obs[cam].reshape(-1, 3), axis=0)) >= 8  # several surfaces in view
        expert = e.scripted_demonstrator()
        first = obs["rgb_static"].copy()
        while not e.success():
            obs, *_ = e.step(expert(obs))
        changed = np.abs(obs["rgb_static"].astype(int) - first).max(axis=2) > 30
        assert changed[120:, :].mean() > 0.01  # the drawer moved in the lower part of the view
    finally:
        e.close()
    e = PlayTableEnv(task="turn_on_led", image_size={"rgb_static": 64, "rgb_gripper": 32})
    try:
        obs, _ = e.reset(seed=1)
        assert obs["rgb_static"].shape == (64, 64, 3) and obs["rgb_gripper"].shape == (32, 32, 3)
    finally:
        e.close()


def test_state_only_mode_renders_nothing(env):
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"robot_obs", "scene_obs"}


def test_same_seed_gives_identical_observations():
    a = PlayTableEnv(task="lift_blue_block_slider", image_size=48)
    b = PlayTableEnv(task="lift_blue_block_slider", image_size=48)
    try:
        b.reset(seed=9)
        b.record(seed=2)  # a different history on b's client
        traces = []
        for e in (a, b):
            obs, _ = e.reset(seed=5)
            expert = e.scripted_demonstrator()
            trace = [obs]
            for _ in range(40):
                obs, *_ = e.step(expert(obs))
                trace.append(obs)
            traces.append(trace)
        for oa, ob in zip(*traces, strict=True):
            for k in oa:
                np.testing.assert_array_equal(oa[k], ob[k])
        other, _ = a.reset(seed=6)
        assert not np.allclose(other["scene_obs"], traces[0][0]["scene_obs"])
    finally:
        a.close()
        b.close()


def test_robot_obs_layout_follows_the_gripper(env):
    obs, _ = env.reset(seed=0, options={"task": "open_drawer"})
    r0 = obs["robot_obs"]
    assert r0.shape == (15,) and obs["scene_obs"].shape == (24,)
    np.testing.assert_allclose(r0[:3], env.tcp_pos())
    assert abs(abs(r0[3]) - math.pi) < 0.05 and abs(r0[4]) < 0.05  # pointing down, as CALVIN's tcp
    assert r0[6] == pytest.approx(0.08, abs=2e-3) and r0[14] == 1.0  # open
    np.testing.assert_array_equal(r0[7:14], 0.0)  # floating gripper: no arm joints
    for _ in range(10):
        obs, *_ = env.step([1, 0, 0, 0, 0, 0.5, -1])
    r = obs["robot_obs"]
    assert r[0] - r0[0] == pytest.approx(0.2, abs=0.02)  # 10 x 0.02 m
    assert r[1] == pytest.approx(r0[1], abs=5e-3) and r[2] == pytest.approx(r0[2], abs=5e-3)
    dyaw = (r[5] - r0[5] + math.pi) % (2 * math.pi) - math.pi
    assert dyaw == pytest.approx(0.25, abs=0.03)  # 10 x 0.5 x 0.05 rad
    assert r[6] < 0.005 and r[14] == -1.0  # closed


SCENE_FIELDS = {  # task -> (scene_obs index, expected change sign or target)
    "move_slider_left": (0, +1),
    "open_drawer": (1, +1),
    "turn_on_lightbulb": (3, +1),
    "lift_red_block_table": (8, +1),
    "lift_blue_block_table": (14, +1),
    "lift_pink_block_table": (20, +1),
}


@pytest.mark.parametrize("task", list(SCENE_FIELDS))
def test_scene_obs_fields_move_with_their_objects(env, task):
    idx, sign = SCENE_FIELDS[task]
    obs, _ = env.reset(seed=2, options={"task": task})
    before = obs["scene_obs"].copy()
    expert = env.scripted_demonstrator()
    while not env.success():
        obs, *_ = env.step(expert(obs))
    after = obs["scene_obs"]
    assert sign * (after[idx] - before[idx]) > 0.02
    untouched = [
        i for i in range(24) if i != idx and not (6 <= i < 24 and (i - 6) // 6 == (idx - 6) // 6)
    ]
    if task == "turn_on_lightbulb":
        assert before[4] == 0 and after[4] == 1
        untouched.remove(4)
    moved = [i for i in untouched if abs(after[i] - before[i]) > 1e-3]
    assert moved == [], f"{task}: unrelated scene_obs fields moved: {moved}"


def test_button_toggles_led_and_rotation_shows_in_euler(env):
    obs, _ = env.reset(seed=0, options={"task": "turn_on_led"})
    expert = env.scripted_demonstrator()
    pressed = 0.0
    while not env.success():
        obs, *_ = env.step(expert(obs))
        pressed = max(pressed, obs["scene_obs"][2])
    assert obs["scene_obs"][5] == 1.0 and pressed > 0.01  # button travel, led on
    obs, _ = env.reset(seed=0, options={"task": "rotate_red_block_left"})
    yaw0 = obs["scene_obs"][11]
    expert = env.scripted_demonstrator()
    while not env.success():
        obs, *_ = env.step(expert(obs))
    turn = (obs["scene_obs"][11] - yaw0 + math.pi) % (2 * math.pi) - math.pi
    assert turn == pytest.approx(math.pi / 2, abs=0.3)


def test_record_returns_a_full_episode():
    e = PlayTableEnv(task="lift_red_block_table", image_size=32)
    try:
        ep = e.record(seed=0)
        assert ep.success and ep.env == "playtable" and ep.task == "lift_red_block_table"
        assert ep.instruction == "grasp and lift the red block" and ep.control_hz == pytest.approx(
            30.0
        )
        assert ep.frames["rgb_static"].shape == (ep.steps, 32, 32, 3)
        assert ep.frames["rgb_gripper"].shape == (ep.steps, 32, 32, 3)
        assert ep.actions.shape == (ep.steps, 7) and len(ep.states) == len(ep.facts) == ep.steps
        assert ep.facts[0]["red_block"] == "on the table" and ep.facts[0]["holding"] == "nothing"
        assert ep.info["final_facts"]["red_block"] == "in the gripper"
        assert ep.info["final_facts"]["holding"] == "the red block"
        assert np.all(np.abs(ep.actions) <= 1.0)
    finally:
        e.close()


# ---------------------------------------------------------------------------------- errors
def test_bad_actions_and_arguments_raise_clear_errors():
    e = PlayTableEnv(task="open_drawer", cameras=())
    try:
        with pytest.raises(EnvError, match="before reset"):
            e.step(NOOP)
        e.reset(seed=0)
        with pytest.raises(EnvError, match=r"shape \(7,\)"):
            e.step(np.zeros(6))
        with pytest.raises(EnvError, match="NaN"):
            e.step([0, 0, np.nan, 0, 0, 0, 1])
        with pytest.raises(EnvError, match="inf"):
            e.step([0, 0, np.inf, 0, 0, 0, 1])
        with pytest.raises(EnvError, match="unknown task 'fly'"):
            e.reset(seed=0, options={"task": "fly"})
    finally:
        e.close()
    with pytest.raises(EnvError, match="unknown task"):
        PlayTableEnv(task="open_the_fridge")
    with pytest.raises(EnvError, match="unknown camera"):
        PlayTableEnv(cameras=("rgb_tactile",))
    with pytest.raises(EnvError, match="image_size"):
        PlayTableEnv(image_size=2)


def test_close_disconnects_the_client():
    e = PlayTableEnv(cameras=())
    client = e._client
    assert p.getConnectionInfo(client)["isConnected"] == 1
    e.close()
    e.close()  # idempotent
    assert p.getConnectionInfo(client)["isConnected"] == 0


# ---------------------------------------------------------------------------------- defective
def test_defective_instructions_cover_four_kinds(env):
    env.reset(seed=0, options={"task": "close_drawer"})  # drawer open at the start
    items = env.defective_instructions(np.random.default_rng(0), per_kind=3)
    assert [d.kind for d in items] == ["visual"] * 3 + ["semantic"] * 3 + ["motion"] * 3 + [
        "out_of_context"
    ] * 3
    assert all(d.text and len(d.reason) > 10 for d in items)
    again = env.defective_instructions(np.random.default_rng(0), per_kind=3)
    assert [d.text for d in again] == [d.text for d in items]
    scene_words = {
        "table",
        "drawer",
        "slider",
        "sliding",
        "cabinet",
        "button",
        "switch",
        "light",
        "led",
        "block",
    }
    for d in items:
        if d.kind == "semantic":
            obj = d.reason.removeprefix("there is no ").removesuffix(" on the play table")
            assert obj in d.text and not any(w in obj for w in scene_words)
    many = env.defective_instructions(np.random.default_rng(1), per_kind=12)
    for d in (d for d in many if d.kind == "visual"):
        if d.reason.startswith("there is no "):
            colour = d.reason.split()[3]
            assert colour not in BLOCKS and f"{colour} block" in d.text
        else:
            block, attr = d.reason.split()[1], d.reason.split()[-1]
            assert block in BLOCKS and f"{attr} {block} block" in d.text
    texts = {d.text for d in many if d.kind == "motion"}
    assert "close the drawer more" not in texts  # the drawer is open: that one does not apply
    state_based = {t for t, _ in _state_motions(env)}
    assert "open the drawer further" in state_based
    env.reset(seed=0, options={"task": "open_drawer"})  # drawer closed
    assert "close the drawer more" in {t for t, _ in _state_motions(env)}


def test_ten_hz_demonstrations_and_questions():
    e = PlayTableEnv(task="place_in_drawer", image_size=16)
    try:
        ep = e.record(seed=3, action_repeat=3)  # 10 Hz: 10 actions per 1 s block
        assert ep.success and ep.control_hz == pytest.approx(10.0)
        assert ep.info["control_steps"] <= 3 * ep.steps and ep.info["control_steps"] > 3 * (
            ep.steps - 1
        )
        assert ep.frames["rgb_static"].shape[0] == ep.steps
        qa = dict(e.questions())
        held = ep.facts[0]["holding"].split()[1]  # started holding a block (place needs one)
        assert qa[f"where is the {held} block now?"] == "in the drawer"
        assert qa["what are you holding?"] == "nothing" and qa["is the drawer open?"] == "yes"
        assert dict(e.questions(ep.facts[0]))["what are you holding?"] == f"the {held} block"
    finally:
        e.close()
    with pytest.raises(EnvError, match="action_repeat"):
        PlayTableEnv(cameras=()).record(seed=0, action_repeat=0)


def test_panda_option_drives_the_arm_by_ik():
    e = PlayTableEnv(task="lift_red_block_table", cameras=(), robot="panda")
    try:
        obs, _ = e.reset(seed=0)
        arm0 = obs["robot_obs"][7:14].copy()
        assert np.abs(arm0).max() > 0.1  # the Panda's 7 joints fill CALVIN's arm slots
        for task in ("lift_red_block_table", "turn_on_led", "push_blue_block_right"):
            ok, _ = run_expert(e, task, 1)
            assert ok, f"panda: {task}"
        assert np.abs(e.robot_obs()[7:14] - arm0).max() > 0.05
        obs, _ = e.reset(seed=0, options={"task": "open_drawer"})
        np.testing.assert_allclose(obs["robot_obs"][:3], e._target_pos, atol=3e-3)  # IK reset
    finally:
        e.close()
    with pytest.raises(EnvError, match="unknown robot 'ur5'"):
        PlayTableEnv(robot="ur5")
