"""``PlayTableEnv``: the CALVIN-like play table as a gymnasium-style env (one PyBullet DIRECT client
per env, TinyRenderer cameras, CALVIN's observation layout, action scaling and 30 Hz control)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pybullet as p

from ..base import CalvinConventions, DefectiveInstruction, EnvError, Episode, validate_action
from . import scene as S
from .tasks import TASK_NAMES, TASKS, Snapshot, SymState, start_states_for

CAMERAS = ("rgb_static", "rgb_gripper")
DEFAULT_SIZES = {"rgb_static": 200, "rgb_gripper": 84}
POS_SCALE, ORN_SCALE = 0.02, 0.05  # CALVIN's relative action scaling (m, rad per unit)
EP_LEN = 360  # CALVIN's steps per subtask
ROLL_PITCH_LIMIT = 0.5  # rad away from pointing straight down
MAX_LAG = 0.05  # commanded TCP target stays within this of the actual TCP (anti wind-up)
LIGHT_RGBA = {
    "lightbulb": ((0.35, 0.35, 0.3, 1), (1.0, 0.95, 0.45, 1)),
    "led": ((0.1, 0.25, 0.1, 1), (0.1, 1.0, 0.2, 1)),
}
ENV = "playtable"
ROBOTS = ("floating", "panda")


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class PlayTableEnv(CalvinConventions):
    """CALVIN-like play table (PyBullet).

    Args:
        task: a CALVIN task name (see ``TASK_NAMES``), or None for chain mode (set subtasks with
            ``set_task``; ``evaluate_chains`` does).
        image_size: int (both cameras) or {camera: int}; default CALVIN's 200 (static) and 84
            (gripper).
        cameras: which of ``"rgb_static"``, ``"rgb_gripper"`` to render; ``()`` = state only.
        max_steps: steps before ``truncated`` (CALVIN: 360 per subtask).
        robot: ``"floating"`` (default: a two-finger gripper held by a fixed constraint) or
            ``"panda"`` (pybullet_data's Franka Panda, the TCP target reached by damped IK;
            ``robot_obs[7:14]`` then holds its 7 arm joints).

    Observation dict: ``robot_obs`` [15] float64 (tcp pos 3, tcp euler 3, gripper width 1, arm
    joints 7 (zeros: the floating gripper has no arm), gripper action 1), ``scene_obs`` [24]
    (slider, drawer, button, switch, lightbulb, led, then pos 3 + euler 3 of the red, blue, pink
    blocks), and per camera uint8 [H, W, 3]. Action [7]: dx, dy, dz, droll, dpitch, dyaw in [-1, 1]
    (x 0.02 m / 0.05 rad), gripper (>= 0 open, < 0 close as CALVIN's +-1).
    """

    name = ENV
    action_dim = 7
    gripper_open = 1.0  # CALVIN: +1 opens, -1 closes (LIBERO is the other way round)
    control_hz = S.CONTROL_HZ

    def __init__(
        self,
        task: str | None = "open_drawer",
        image_size: int | dict[str, int] | None = None,
        cameras: Sequence[str] = CAMERAS,
        max_steps: int = EP_LEN,
        robot: str = "floating",
    ) -> None:
        if robot not in ROBOTS:
            raise EnvError(f"{ENV}: unknown robot {robot!r}; choose one of {ROBOTS}")
        if task is not None and task not in TASKS:
            raise EnvError(f"{ENV}: unknown task {task!r}; choose one of {', '.join(TASK_NAMES)}")
        bad = [c for c in cameras if c not in CAMERAS]
        if bad:
            raise EnvError(
                f"{ENV}: unknown camera(s) {bad}; choose from {CAMERAS} or () for state only"
            )
        if isinstance(image_size, dict):
            sizes = {**DEFAULT_SIZES, **image_size}
        elif image_size is None:
            sizes = dict(DEFAULT_SIZES)
        else:
            sizes = dict.fromkeys(CAMERAS, image_size)
        wrong = {c: v for c, v in sizes.items() if not isinstance(v, int) or isinstance(v, bool)}
        if wrong:
            raise EnvError(
                f"{ENV}: image_size must be an int or {{camera: int}} (pixels), got {image_size!r}; "
                "e.g. image_size=128 or image_size={'rgb_static': 200}"
            )
        if any(v < 8 for v in sizes.values()):
            raise EnvError(f"{ENV}: image_size must be >= 8 pixels, got {sizes}")
        if max_steps < 1:
            raise EnvError(f"{ENV}: max_steps must be >= 1, got {max_steps}")
        self.cameras = tuple(cameras)
        self.sizes = sizes
        self.max_steps = max_steps
        self.task = task
        self._client = p.connect(p.DIRECT)
        self.robot = robot
        self.ids = S.build_scene(self._client, robot)
        self._rng = np.random.default_rng(0)
        self._task_serial = 0
        self._start: Snapshot | None = None
        self._steps = 0
        self._led = 0
        self._button_down = False
        self._lights = {"lightbulb": -1, "led": -1}
        self._target_pos = np.array([0.0, -0.05, 0.2])
        self._target_rpy = np.array(S.DOWN_RPY)
        self._grip = 1.0
        self.seed: int | None = None

    # ------------------------------------------------------------------ properties
    @property
    def instruction(self) -> str:
        """The current task's natural-language instruction (CALVIN's annotation)."""
        if self.task is None:
            raise EnvError(f"{ENV}: no task set; pass task=... or call set_task(name)")
        return TASKS[self.task].instruction

    @property
    def gripper_command(self) -> float:
        """The gripper action that keeps the gripper as it is now (+1 open, -1 closed): a start
        state may have a block in the hand."""
        return float(self._grip)

    # ------------------------------------------------------------------ reset / step
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict, dict]:
        """Start an episode. options: ``{"task": name}`` to switch task, ``{"state": symbolic}`` to
        start from a given CALVIN symbolic state (else one where the task is feasible is drawn)."""
        self._check_open()
        options = dict(options or {})
        if "task" in options:
            if options["task"] not in TASKS:
                raise EnvError(
                    f"{ENV}: unknown task {options['task']!r}; choose one of {', '.join(TASK_NAMES)}"
                )
            self.task = options["task"]
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        state = options.get("state")
        if state is None:
            if self.task is None:
                raise EnvError(
                    f"{ENV}: chain mode (task=None) needs options={{'state': ...}} on reset"
                )
            candidates = _start_states(self.task)
            state = candidates[int(self._rng.integers(len(candidates)))]
        self._realise(state)
        if self.task is not None:
            self.set_task(self.task)
        return self._obs(), self._info(False)

    def set_task(self, task: str) -> None:
        """Begin ``task`` from the current physical state (a chain's next subtask): the oracle
        compares against the state now, and the step count restarts."""
        if task not in TASKS:
            raise EnvError(f"{ENV}: unknown task {task!r}; choose one of {', '.join(TASK_NAMES)}")
        self.task = task
        self._start = self.snapshot()
        self._steps = 0
        self._task_serial += 1

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        """Apply one 30 Hz relative action [7]; returns (obs, reward, terminated, truncated, info)."""
        self._check_open()
        if self._start is None:
            raise EnvError(f"{ENV}: step() before reset(); call env.reset(seed=...) first")
        a = np.clip(validate_action(action, 7, env=ENV), -1.0, 1.0)
        self._apply(a)
        self._steps += 1
        success = self.success()
        truncated = self._steps >= self.max_steps and not success
        return self._obs(), float(success), success, truncated, self._info(success)

    def success(self) -> bool:
        """Whether the current task is achieved between its start and now (CALVIN's oracle)."""
        if self._start is None or self.task is None:
            return False
        return bool(TASKS[self.task].check(self._start, self.snapshot()))

    # ------------------------------------------------------------------ control
    def _apply(self, a: np.ndarray) -> None:
        c, g = self._client, self.ids.gripper
        tcp = self.tcp_pos()
        self._target_pos = np.clip(
            self._target_pos + a[:3] * POS_SCALE, S.WORKSPACE_LO, S.WORKSPACE_HI
        )
        self._target_pos = tcp + np.clip(self._target_pos - tcp, -MAX_LAG, MAX_LAG)
        rpy = self._target_rpy + a[3:6] * ORN_SCALE
        rpy[0] = np.clip(rpy[0], math.pi - ROLL_PITCH_LIMIT, math.pi + ROLL_PITCH_LIMIT)
        rpy[1] = np.clip(rpy[1], -ROLL_PITCH_LIMIT, ROLL_PITCH_LIMIT)
        rpy[2] = _wrap(rpy[2])
        self._target_rpy = rpy
        self._grip = 1.0 if a[6] >= 0 else -1.0
        orn = p.getQuaternionFromEuler(rpy.tolist())
        if self.ids.arm:
            self._drive_arm(self._target_pos, orn)
        else:
            p.changeConstraint(
                self.ids.constraint,
                self._target_pos.tolist(),
                orn,
                maxForce=S.GRIPPER_FORCE,
                physicsClientId=c,
            )
        width = S.FINGER_LIMIT if self._grip > 0 else 0.0
        for j in self.ids.fingers:
            p.setJointMotorControl2(
                g,
                j,
                p.POSITION_CONTROL,
                targetPosition=width,
                force=S.FINGER_FORCE,
                maxVelocity=0.6,
                physicsClientId=c,
            )
        self._simulate(S.ACTION_REPEAT)

    def _arm_ik(
        self, pos: Sequence[float], orn: Sequence[float], null_space: bool = True
    ) -> list[float]:
        """Panda joint angles [7] putting the TCP at ``pos``/``orn``: PyBullet's damped IK from the
        current joints, with the rest pose as null-space target (``null_space``) or exact."""
        c, g = self._client, self.ids.gripper
        kw: dict[str, Any] = {}
        if null_space:
            lo = [p.getJointInfo(g, j, physicsClientId=c)[8] for j in self.ids.arm] + [0.0, 0.0]
            hi = [p.getJointInfo(g, j, physicsClientId=c)[9] for j in self.ids.arm] + [
                S.FINGER_LIMIT
            ] * 2
            kw = dict(
                lowerLimits=lo,
                upperLimits=hi,
                jointRanges=[h - low for low, h in zip(lo, hi, strict=True)],
                restPoses=list(S.PANDA_REST) + [S.FINGER_LIMIT] * 2,
            )
        q = p.calculateInverseKinematics(
            g,
            self.ids.tcp_link,
            list(pos),
            list(orn),
            maxNumIterations=100,
            residualThreshold=1e-6,
            physicsClientId=c,
            **kw,
        )
        return list(q[:7])

    def _drive_arm(self, pos: np.ndarray, orn: Sequence[float]) -> None:
        q = self._arm_ik(pos, orn, null_space=False)
        p.setJointMotorControlArray(
            self.ids.gripper,
            list(self.ids.arm),
            p.POSITION_CONTROL,
            targetPositions=q,
            forces=[87.0] * 4 + [12.0] * 3,
            positionGains=[0.3] * 7,
            physicsClientId=self._client,
        )

    def _simulate(self, n: int) -> None:
        c, t, j = self._client, self.ids.table, self.ids.joints
        for _ in range(n):
            p.stepSimulation(physicsClientId=c)
        button = p.getJointState(t, j["base__button"], physicsClientId=c)[0]
        if not self._button_down and button > S.BUTTON_PRESSED:
            self._button_down, self._led = True, 1 - self._led
        elif self._button_down and button < S.BUTTON_RELEASED:
            self._button_down = False
        self._update_lights()

    def _update_lights(self) -> None:
        for name, link, on in (
            ("lightbulb", "light_link", self.lightbulb()),
            ("led", "led_link", self._led),
        ):
            if self._lights[name] != on:
                p.changeVisualShape(
                    self.ids.table,
                    self.ids.links[link],
                    rgbaColor=LIGHT_RGBA[name][on],
                    physicsClientId=self._client,
                )
                self._lights[name] = on

    def lightbulb(self) -> int:
        """Lightbulb state: on while the switch is past half its travel (as CALVIN's switch)."""
        q = p.getJointState(
            self.ids.table, self.ids.joints["base__switch"], physicsClientId=self._client
        )[0]
        return int(q > S.SWITCH_ON)

    # ------------------------------------------------------------------ state
    def _tcp(self) -> tuple[Any, Any]:
        g, c = self.ids.gripper, self._client
        if self.ids.tcp_link < 0:
            return p.getBasePositionAndOrientation(g, physicsClientId=c)
        ls = p.getLinkState(g, self.ids.tcp_link, computeForwardKinematics=True, physicsClientId=c)
        return ls[4], ls[5]

    def tcp_pos(self) -> np.ndarray:
        """Actual TCP position [3] (m)."""
        return np.asarray(self._tcp()[0])

    def tcp_orn(self) -> np.ndarray:
        """Actual TCP orientation quaternion [4] (x, y, z, w)."""
        return np.asarray(self._tcp()[1])

    def joint(self, name: str) -> float:
        """Position of a table joint (``base__drawer``, ``base__slide``, ``base__switch``, ``base__button``)."""
        return float(
            p.getJointState(self.ids.table, self.ids.joints[name], physicsClientId=self._client)[0]
        )

    def block_pose(self, block: str) -> tuple[np.ndarray, np.ndarray]:
        """Position [3] and quaternion [4] of ``block``."""
        pos, orn = p.getBasePositionAndOrientation(
            self.ids.blocks[block], physicsClientId=self._client
        )
        return np.asarray(pos), np.asarray(orn)

    def contacts(self, uid: int) -> set[tuple[int, int]]:
        """(body, link) pairs body ``uid`` touches after the last physics step."""
        return {(c[2], c[4]) for c in p.getContactPoints(bodyA=uid, physicsClientId=self._client)}

    def robot_obs(self) -> np.ndarray:
        """CALVIN's robot_obs [15]."""
        c, g = self._client, self.ids.gripper
        width = sum(p.getJointState(g, j, physicsClientId=c)[0] for j in self.ids.fingers)
        euler = p.getEulerFromQuaternion(self.tcp_orn().tolist())
        arm = [p.getJointState(g, j, physicsClientId=c)[0] for j in self.ids.arm] or [0.0] * 7
        return np.concatenate([self.tcp_pos(), euler, [width], arm, [self._grip]])

    def scene_obs(self) -> np.ndarray:
        """CALVIN's scene_obs [24]."""
        doors = [
            self.joint(n) for n in ("base__slide", "base__drawer", "base__button", "base__switch")
        ]
        out = [*doors, float(self.lightbulb()), float(self._led)]
        for b in S.BLOCKS:
            pos, orn = self.block_pose(b)
            out += [*pos, *p.getEulerFromQuaternion(orn.tolist())]
        return np.asarray(out)

    def snapshot(self) -> Snapshot:
        """The privileged state the task oracle compares (see ``tasks`` for the layout)."""
        c, ids = self._client, self.ids
        blocks = {}
        for b, uid in ids.blocks.items():
            pos, orn = p.getBasePositionAndOrientation(uid, physicsClientId=c)
            lin, ang = p.getBaseVelocity(uid, physicsClientId=c)
            blocks[b] = {
                "uid": uid,
                "pos": np.asarray(pos),
                "orn": np.asarray(orn),
                "lin_vel": np.asarray(lin),
                "ang_vel": np.asarray(ang),
                "contacts": self.contacts(uid),
            }
        return {
            "robot": {
                "uid": ids.gripper,
                "contacts": self.contacts(ids.gripper),
                "tcp": self.tcp_pos(),
            },
            "table": {"uid": ids.table, "links": dict(ids.links)},
            "blocks": blocks,
            "doors": {n: self.joint(n) for n in ("base__slide", "base__drawer")},
            "lights": {"lightbulb": self.lightbulb(), "led": self._led},
        }

    def facts(self) -> dict[str, str]:
        """Progress facts for context-grounded questions ("where is the red block?")."""
        ids = self.ids
        out: dict[str, str] = {}
        held = []
        for b, uid in ids.blocks.items():
            touch = self.contacts(uid)
            bodies = {t[0] for t in touch}
            links = {t[1] for t in touch if t[0] == ids.table}
            z = self.block_pose(b)[0][2]
            others = [
                o
                for o, u in ids.blocks.items()
                if u in bodies
                and z - self.block_pose(o)[0][2] > 0.8 * (S.BLOCK_HALF[o][2] + S.BLOCK_HALF[b][2])
            ]
            if ids.gripper in bodies and len(bodies) == 1:
                where = "in the gripper"
                held.append(b)
            elif ids.links["drawer_link"] in links:
                where = "in the drawer"
            elif ids.links["plank_link"] in links:
                where = "in the sliding cabinet"
            elif others:
                where = f"on the {others[0]} block"
            elif -1 in links:
                where = "on the table"
            else:
                where = "moving"
            out[f"{b}_block"] = where
        out["holding"] = f"the {held[0]} block" if held else "nothing"
        out["drawer"] = "open" if self.joint("base__drawer") > 0.1 else "closed"
        out["sliding_door"] = "left" if self.joint("base__slide") > S.SLIDER_LIMIT / 2 else "right"
        out["lightbulb"] = "on" if self.lightbulb() else "off"
        out["led"] = "on" if self._led else "off"
        return out

    # ------------------------------------------------------------------ observation
    def observe(self) -> dict[str, np.ndarray]:
        """The current observation (robot_obs [15], scene_obs [24], camera images [H, W, 3])."""
        return self._obs()

    def _obs(self) -> dict[str, np.ndarray]:
        obs = {"robot_obs": self.robot_obs(), "scene_obs": self.scene_obs()}
        for cam in self.cameras:
            obs[cam] = self.render(cam)
        return obs

    def _info(self, success: bool) -> dict[str, Any]:
        return {
            "success": success,
            "task": self.task,
            "instruction": TASKS[self.task].instruction if self.task else None,
            "steps": self._steps,
        }

    def render(self, camera: str = "rgb_static") -> np.ndarray:
        """Render ``camera`` with TinyRenderer: uint8 [H, W, 3]."""
        if camera not in CAMERAS:
            raise EnvError(f"{ENV}: unknown camera {camera!r}; choose from {CAMERAS}")
        size = self.sizes[camera]
        if camera == "rgb_static":
            # in front of and above the table, the whole desk in view (CALVIN's static camera
            # looks from the front-right; ours from the front, centred)
            view = p.computeViewMatrix(
                (0.0, -0.85, 0.75), (0.0, 0.02, -0.05), (0, 0, 1), physicsClientId=self._client
            )
            proj = p.computeProjectionMatrixFOV(50, 1.0, 0.05, 5.0, physicsClientId=self._client)
        else:
            rot = np.asarray(p.getMatrixFromQuaternion(self.tcp_orn().tolist())).reshape(3, 3)
            eye = self.tcp_pos() + rot @ np.array([0.035, 0.0, -0.075])
            target = eye + rot @ np.array([-0.02, 0.0, 0.2])
            view = p.computeViewMatrix(
                eye.tolist(),
                target.tolist(),
                (rot @ np.array([1.0, 0, 0])).tolist(),
                physicsClientId=self._client,
            )
            proj = p.computeProjectionMatrixFOV(75, 1.0, 0.01, 2.0, physicsClientId=self._client)
        img = p.getCameraImage(
            size,
            size,
            view,
            proj,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            shadow=0,
            physicsClientId=self._client,
        )[2]
        return np.asarray(img, dtype=np.uint8).reshape(size, size, 4)[:, :, :3].copy()

    # ------------------------------------------------------------------ scene setup
    def _set_gripper(self, pos: Sequence[float], yaw: float, open_: bool = True) -> None:
        c, g = self._client, self.ids.gripper
        self._target_pos = np.asarray(pos, dtype=np.float64)
        self._target_rpy = np.array([math.pi, 0.0, yaw])
        orn = p.getQuaternionFromEuler(self._target_rpy.tolist())
        if self.ids.arm:  # iterate IK on the kinematic state until the TCP sits at the pose
            for k in range(30):  # null-space IK first (a natural posture), then exact
                for j, q in zip(
                    self.ids.arm, self._arm_ik(pos, orn, null_space=k < 10), strict=True
                ):
                    p.resetJointState(g, j, q, physicsClientId=c)
            self._drive_arm(np.asarray(pos), orn)
        else:
            p.resetBasePositionAndOrientation(g, pos, orn, physicsClientId=c)
            p.resetBaseVelocity(g, (0, 0, 0), (0, 0, 0), physicsClientId=c)
        for j in self.ids.fingers:
            width = S.FINGER_LIMIT if open_ else 0.0
            p.resetJointState(g, j, width, physicsClientId=c)
            p.setJointMotorControl2(
                g,
                j,
                p.POSITION_CONTROL,
                targetPosition=width,
                force=S.FINGER_FORCE,
                maxVelocity=0.6,
                physicsClientId=c,
            )
        if not self.ids.arm:
            p.changeConstraint(
                self.ids.constraint, list(pos), orn, maxForce=S.GRIPPER_FORCE, physicsClientId=c
            )
        self._grip = 1.0 if open_ else -1.0

    def _place_block(self, block: str, pos: Sequence[float], yaw: float) -> None:
        uid = self.ids.blocks[block]
        p.resetBasePositionAndOrientation(
            uid, list(pos), p.getQuaternionFromEuler((0, 0, yaw)), physicsClientId=self._client
        )
        p.resetBaseVelocity(uid, (0, 0, 0), (0, 0, 0), physicsClientId=self._client)

    def _table_spot(self, taken: list[np.ndarray]) -> np.ndarray:
        for _ in range(1000):
            xy = np.array([self._rng.uniform(*S.BLOCK_AREA_X), self._rng.uniform(*S.BLOCK_AREA_Y)])
            if all(S.spot_clear(xy, t) for t in taken):
                return xy
        raise EnvError(
            f"{ENV}: could not lay out the blocks on the table; this is a bug in the layout"
        )

    def _realise(self, state: SymState) -> None:
        """Put the physical scene into the CALVIN symbolic ``state`` (joints, lights, blocks)."""
        c, t, j, rng = self._client, self.ids.table, self.ids.joints, self._rng
        # rebuild the world (3 ms): no contact cache or solver warm start survives from earlier
        # episodes, so the same seed gives bit-identical episodes whatever ran before
        self.ids = S.build_scene(c, self.robot)
        t, j = self.ids.table, self.ids.joints
        self._lights = {"lightbulb": -1, "led": -1}
        drawer = S.DRAWER_OPEN if state["drawer"] == "open" else S.DRAWER_CLOSED
        slider = S.SLIDER_LEFT if state["slider"] == "left" else S.SLIDER_RIGHT
        switch = S.SWITCH_LIMIT - 0.005 if state["lightbulb"] else 0.005
        for name, q in (
            ("base__drawer", drawer),
            ("base__slide", slider),
            ("base__switch", switch),
            ("base__button", 0.0),
        ):
            p.resetJointState(t, j[name], q, physicsClientId=c)
        self._led, self._button_down = int(state["led"]), False
        self._set_gripper(
            (rng.uniform(-0.05, 0.05), rng.uniform(-0.1, -0.04), rng.uniform(0.17, 0.22)),
            rng.uniform(-0.2, 0.2),
        )
        taken: list[np.ndarray] = []
        where = {b: state[f"{b}_block"] for b in S.BLOCKS}
        order = sorted(S.BLOCKS, key=lambda b: where[b] == "stacked_top")  # bottoms before tops
        drawer_slots = list(rng.permutation([-0.14, 0.0, 0.14]))
        shelf_slots = {
            k: [0.10, 0.21] if rng.random() < 0.5 else [0.21, 0.10]
            for k in ("slider_left", "slider_right")
        }
        for k in shelf_slots:  # one block on a side: anywhere in the middle of that half
            if sum(where[b] == k for b in S.BLOCKS) == 1:
                shelf_slots[k] = [rng.uniform(0.13, 0.19)]
        grasp = None
        for b in order:
            hz = S.BLOCK_HALF[b][2]
            yaw = rng.uniform(-math.pi / 4, math.pi / 4)
            loc = where[b]
            if loc in ("table", "stacked_bottom", "grasped"):
                xy = self._table_spot(taken)
                taken.append(xy)
                self._place_block(b, (xy[0], xy[1], hz + 1e-4), yaw)
                grasp = b if loc == "grasped" else grasp
            elif loc in ("slider_left", "slider_right"):
                sign = -1 if loc == "slider_left" else 1
                slot = shelf_slots[loc].pop()
                x = sign * (slot + rng.uniform(-0.01, 0.01))
                y = rng.uniform(0.28, 0.31)
                self._place_block(b, (x, y, S.PLANK_TOP + hz + 1e-4), rng.uniform(-0.3, 0.3))
            elif loc == "drawer":
                x = float(drawer_slots.pop())
                y = S.TABLE_Y[0] - drawer + 0.11 + rng.uniform(-0.015, 0.015)
                self._place_block(
                    b, (x + rng.uniform(-0.02, 0.02), y, S.DRAWER_FLOOR_Z + hz + 1e-4), yaw
                )
            elif loc == "stacked_top":
                below = next(o for o in S.BLOCKS if where[o] == "stacked_bottom")
                pos, orn = self.block_pose(below)
                top = pos[2] + S.BLOCK_HALF[below][2] + hz + 1e-4
                self._place_block(b, (pos[0], pos[1], top), S.yaw_of(orn) + rng.uniform(-0.2, 0.2))
            else:
                raise EnvError(f"{ENV}: unknown block location {loc!r} in state {state}")
        for name, force in S.JOINT_FRICTION.items():  # friction: a zero-velocity motor
            p.setJointMotorControl2(
                t, j[name], p.VELOCITY_CONTROL, targetVelocity=0, force=force, physicsClientId=c
            )
        p.setJointMotorControl2(
            t,
            j["base__button"],
            p.POSITION_CONTROL,
            targetPosition=0.0,
            force=3.0,
            physicsClientId=c,
        )
        self._simulate(30)
        if grasp is not None:
            self._pregrasp(grasp)
        self._start = None
        self._steps = 0

    def _pregrasp(self, block: str) -> None:
        """Reach a "grasped" start state physically: run the lift expert (not part of the episode)."""
        from .scripted import ScriptedDemonstrator

        task, keep = self.task, self._task_serial
        self.set_task(f"lift_{block}_block_table")
        expert = ScriptedDemonstrator(self)
        for _ in range(EP_LEN):
            self._apply(np.clip(expert(None), -1, 1))
            if self.success() and expert.done:
                break
        else:
            raise EnvError(
                f"{ENV}: could not pre-grasp the {block} block for a grasped start state (seed {self.seed})"
            )
        self.task, self._task_serial = task, keep

    # ------------------------------------------------------------------ experts, data
    def scripted_demonstrator(self, action_repeat: int = 1) -> Callable[[Any], np.ndarray]:
        """A waypoint policy ``obs -> action [7]`` using privileged state; it re-plans whenever the
        task changes (``reset``/``set_task``), so one expert serves a whole chain.
        ``action_repeat`` > 1 scales its deltas for actions held that many control steps (3 gives
        10 Hz demonstrations: 10 actions per 1 s block)."""
        from .scripted import ScriptedDemonstrator

        return ScriptedDemonstrator(self, action_repeat=action_repeat)

    def record(
        self,
        policy: Callable[[Any], Any] | None = None,
        seed: int | None = None,
        max_steps: int | None = None,
        action_repeat: int = 1,
        stop_on_success: bool = True,
    ) -> Episode:
        """Roll out ``policy`` (default: the scripted expert) from ``reset(seed)`` for at most
        ``max_steps`` control steps (default ``self.max_steps``), stopping at success unless told
        not to. Each recorded step holds the observation before the action, the action, the
        robot/scene state and the progress facts; ``action_repeat`` holds each action that many
        control steps (3: 10 Hz demonstrations)."""
        if action_repeat < 1:
            raise EnvError(f"{ENV}: action_repeat must be >= 1, got {action_repeat}")
        obs, _ = self.reset(seed=seed)
        policy = policy or self.scripted_demonstrator(action_repeat=action_repeat)
        limit = self.max_steps if max_steps is None else int(max_steps)
        frames: dict[str, list[np.ndarray]] = {c: [] for c in self.cameras}
        actions, states, facts = [], [], []
        success, control = False, 0
        while control < limit and not (success and stop_on_success):
            for c in self.cameras:
                frames[c].append(obs[c])
            states.append({"robot_obs": obs["robot_obs"], "scene_obs": obs["scene_obs"]})
            facts.append(self.facts())
            action = np.asarray(policy(obs), dtype=np.float64)
            actions.append(action)
            for _ in range(action_repeat):
                obs, _, _, _, info = self.step(action)
                control += 1
                success = success or bool(info["success"])
                if (success and stop_on_success) or control >= limit:
                    break
        sizes = {c: self.sizes[c] for c in self.cameras}
        return Episode(
            env=ENV,
            task=str(self.task),
            instruction=self.instruction,
            seed=-1 if seed is None else int(seed),
            frames={
                c: np.stack(v) if v else np.zeros((0, sizes[c], sizes[c], 3), np.uint8)
                for c, v in frames.items()
            },
            actions=np.stack(actions) if actions else np.zeros((0, 7)),
            states=states,
            facts=facts,
            success=success,
            steps=len(actions),
            control_hz=self.control_hz / action_repeat,
            info={"control_steps": control, "final_facts": self.facts()},
        )

    def questions(self, facts: dict[str, str] | None = None) -> list[tuple[str, str]]:
        """Context-grounded (question, answer) pairs from progress facts (default: now):
        "where is the red block now?" -> "in the drawer", "what are you holding?", "is the drawer
        open?", "is the light bulb on?", "is the led on?", "where is the sliding door?"."""
        facts = self.facts() if facts is None else facts
        out = [(f"where is the {b} block now?", facts[f"{b}_block"]) for b in S.BLOCKS]
        out.append(("what are you holding?", facts["holding"]))
        out.append(("is the drawer open?", "yes" if facts["drawer"] == "open" else "no"))
        out.append(("is the light bulb on?", "yes" if facts["lightbulb"] == "on" else "no"))
        out.append(("is the led on?", "yes" if facts["led"] == "on" else "no"))
        out.append(("where is the sliding door?", f"on the {facts['sliding_door']}"))
        return out

    def defective_instructions(
        self, rng: np.random.Generator, per_kind: int = 2
    ) -> list[DefectiveInstruction]:
        """``per_kind`` infeasible instructions of each of the four kinds (visual, semantic,
        motion, out_of_context) for the current scene, each with a reason."""
        from .defective import defective_instructions

        return defective_instructions(np.random.default_rng(rng), self, per_kind)

    def _check_open(self) -> None:
        if self._client is None or self._client < 0:
            raise EnvError(f"{ENV}: env is closed; create a new PlayTableEnv")

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if self._client is not None and self._client >= 0:
            try:
                p.disconnect(physicsClientId=self._client)
            except p.error:
                pass
            self._client = -1

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


_START_STATES: dict[str, list[SymState]] = {}


def _start_states(task: str) -> list[SymState]:
    if task not in _START_STATES:
        _START_STATES[task] = start_states_for(task)
    return _START_STATES[task]
