"""``TabletopEnv``: a LIBERO-like MuJoCo tabletop with LIBERO's observation and action conventions.

Action (7,), LIBERO's OSC_POSE delta convention at 20 Hz: ``a[:3]`` in [-1, 1] moves the gripper
by up to 0.05 m per step, ``a[3:6]`` rotates it by up to 0.5 rad per step (axis-angle, world
frame), ``a[6]`` is the gripper: -1 open, +1 close. Values outside [-1, 1] are clipped.

Observation (dict, LIBERO's keys): ``agentview_image`` and ``robot0_eye_in_hand_image``
(uint8 [H, W, 3], upright, i.e. as LIBERO's after the usual 180-degree flip) when cameras are on,
``robot0_eef_pos`` (3,), ``robot0_eef_quat`` (4,, x y z w as robosuite), ``robot0_gripper_qpos``
(2,: left finger, minus right finger, as robosuite's Panda gripper) and ``robot0_gripper_qvel``.

Grasping: the gripper (``robot="gripper"``, the default) is a mocap body moved kinematically,
its path interpolated over the physics substeps, with two position-controlled slide fingers; with
``robot="arm"`` the same gripper sits on a 7-DoF arm whose joints follow damped-least-squares IK
of the commanded TCP pose. A grasp forms when the gripper is commanded closed (``a[6] > 0``) and
both finger pads touch the same graspable body. A free object is then carried rigidly with the
gripper (a kinematic attachment); a grasped drawer handle or stove knob makes the drawer slide /
the knob turn with the gripper along its joint, within the joint's range (the grasp slips when
the gripper leaves the handle or pulls past a stop). The grasp ends when the gripper is
commanded open (``a[6] < 0``) and the object falls from there. This is the documented stand-in
for frictional grasping, which slips at the 10 ms physics step we use for speed (and bites into
thin primitives); placing, stacking, pushing and falling are physical. Physics: 10 ms steps,
5 per 20 Hz control step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sa_moe.plugins.envs.base import (
    DefectiveInstruction,
    EnvError,
    Episode,
    ensure_headless_gl,
    validate_action,
)

ensure_headless_gl()

try:
    import mujoco  # noqa: E402  (MUJOCO_GL must be set before this import)
except Exception as _err:  # noqa: BLE001 - e.g. MUJOCO_GL=osmesa without libOSMesa
    import os as _os

    raise EnvError(
        f"tabletop: importing mujoco failed with MUJOCO_GL={_os.environ.get('MUJOCO_GL')!r} "
        f"({type(_err).__name__}: {_err}); install that backend (OSMesa: apt-get install "
        "libosmesa6) or unset MUJOCO_GL to use EGL"
    ) from _err

from sa_moe.plugins.envs.tabletop import objects as O  # noqa: E402
from sa_moe.plugins.envs.tabletop.geometry import (  # noqa: E402, F401 (re-exported)
    POS_SCALE,
    ROT_SCALE,
    WORKSPACE,
    quat_conj,
    quat_from_rotvec,
    quat_mul,
    quat_to_rotvec,
    quat_yaw,
    yaw_quat,
)
from sa_moe.plugins.envs.tabletop.language import Goal  # noqa: E402
from sa_moe.plugins.envs.tabletop.rendering import make_renderer  # noqa: E402
from sa_moe.plugins.envs.tabletop.scene import (  # noqa: E402
    ARM_JOINTS,
    ARM_SEED,
    CONTROL_HZ,
    FINGER_OPEN,
    HOME,
    SUBSTEPS,
    scene_xml,
)
from sa_moe.plugins.envs.tabletop.suites import (  # noqa: E402
    NUM_INIT_STATES,
    TaskSpec,
    get_task,
    initial_layout,
)

CAMERAS = ("agentview", "robot0_eye_in_hand")
#: contact force (N) and torque about the grip site (N m) on the finger pads, world frame, one row
#: per physics substep of the last control step: float32 [SUBSTEPS, 6]
FORCE_TORQUE_KEY = "robot0_gripper_force_torque"
ROBOTS = ("gripper", "arm")  # floating mocap gripper (default) or a 7-DoF arm driven by DLS IK
SETTLE_STEPS = 20  # physics steps after a reset (0.2 s) so objects come to rest

Policy = Callable[[dict[str, np.ndarray]], np.ndarray]


class TabletopEnv:
    """A LIBERO-like tabletop task (gymnasium-style API).

    ``TabletopEnv(suite="spatial", task=0, image_size=128)``; ``image_size=None`` or
    ``cameras=()`` gives a state-only env with no renderer. ``reset(seed=i)`` loads initial state
    ``i`` (0..49 are the benchmark's fixed states); ``step(a)`` returns LIBERO-style obs, reward
    (1.0 on success), terminated (success), truncated (step limit) and info with ``"success"``.

    Args:
        suite: "spatial" | "object" | "goal" | "long".
        task: index 0..9 in the suite, or the task's name (``TASKS[suite][i].name``).
        image_size: side of both square camera images [px]; None = state only.
        cameras: which of ``CAMERAS`` to render (``()`` = state only).
        max_steps: step limit for ``truncated``/``record`` (default: LIBERO's for the suite).
        instruction_index: which paraphrase ``instruction`` returns (0 = canonical).
    """

    metadata = {"render_fps": CONTROL_HZ}
    name = "tabletop"
    action_dim = 7
    gripper_open = -1.0  # LIBERO: -1 opens, +1 closes
    control_hz = CONTROL_HZ
    num_init_states = NUM_INIT_STATES

    def __init__(
        self,
        suite: str = "spatial",
        task: int | str = 0,
        image_size: int | None = 128,
        cameras: Sequence[str] = CAMERAS,
        max_steps: int | None = None,
        instruction_index: int = 0,
        robot: str = "gripper",
    ) -> None:
        self.spec: TaskSpec = get_task(suite, task)
        if robot not in ROBOTS:
            raise EnvError(f"tabletop: unknown robot {robot!r}; available: {', '.join(ROBOTS)}")
        self.robot = robot
        self.suite = suite
        self.goal: Goal = self.spec.goal
        if image_size is not None and (not isinstance(image_size, int) or image_size < 8):
            raise EnvError(
                f"tabletop: image_size must be an int >= 8 or None (state-only), got {image_size!r}"
            )
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown:
            raise EnvError(
                f"tabletop: unknown camera(s) {unknown}; available: {', '.join(CAMERAS)}"
            )
        self.cameras: tuple[str, ...] = tuple(cameras) if image_size is not None else ()
        self.image_size = image_size if self.cameras else None
        self.max_steps = int(max_steps) if max_steps is not None else self.spec.max_steps
        if not 0 <= instruction_index < len(self.spec.instructions):
            raise EnvError(
                f"tabletop: instruction_index {instruction_index} out of range "
                f"(0..{len(self.spec.instructions) - 1})"
            )
        self.instruction_index = instruction_index

        offscreen = max(256, self.image_size or 0)
        self.model = mujoco.MjModel.from_xml_string(scene_xml(self.spec, offscreen, robot))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._body = {m.body(i).name: i for i in range(m.nbody)}
        self._movables = [n for n, k in self.spec.objects.items() if O.CATALOGUE[k].movable]
        self._qadr = {n: int(m.jnt_qposadr[m.joint(f"{n}_free").id]) for n in self._movables}
        self._vadr = {n: int(m.jnt_dofadr[m.joint(f"{n}_free").id]) for n in self._movables}
        graspable = list(self._movables)
        graspable += [b for b in ("cabinet_drawer", "stove_knob") if b in self._body]
        self._graspable_body = {self._body[b]: b for b in graspable}
        # a held drawer/knob: (qpos adr, dof adr, value, TCP pos, TCP yaw at the grasp, range)
        self._joint_hold: tuple | None = None
        self._joint_last = 0.0
        self._pad = (m.geom("pad_left").id, m.geom("pad_right").id)
        self._grip_body = self._body["gripper"]
        self._mocap = int(m.body_mocapid[self._grip_body])  # -1 on the arm
        self._site = m.site("grip_site").id
        if robot == "arm":
            jids = [m.joint(j).id for j in ARM_JOINTS]
            self._arm_q = np.array([m.jnt_qposadr[j] for j in jids])
            self._arm_v = np.array([m.jnt_dofadr[j] for j in jids])
            self._arm_range = m.jnt_range[jids].copy()
            self._ik_data = mujoco.MjData(m)
        self._home_q: np.ndarray | None = None
        self._fingers = (
            int(m.jnt_qposadr[m.joint("finger_left_slide").id]),
            int(m.jnt_qposadr[m.joint("finger_right_slide").id]),
        )
        self._finger_dofs = (
            int(m.jnt_dofadr[m.joint("finger_left_slide").id]),
            int(m.jnt_dofadr[m.joint("finger_right_slide").id]),
        )
        self._drawer_q = (
            int(m.jnt_qposadr[m.joint("cabinet_drawer_slide").id])
            if "cabinet" in self.spec.fixtures
            else None
        )
        self._knob_q = (
            int(m.jnt_qposadr[m.joint("stove_knob_hinge").id])
            if "stove" in self.spec.fixtures
            else None
        )
        self._burner = m.geom("stove_burner").id if "stove" in self.spec.fixtures else None
        self._renderer: mujoco.Renderer | None = (
            make_renderer(m, self.image_size) if self.image_size else None
        )
        self.held: str | None = None
        self._held_ctrl = np.zeros(2)
        self._carry_rel = (np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
        self.steps = 0
        self.seed: int | None = None
        self._success = False
        self._closed = False
        self._ft = np.zeros((SUBSTEPS, 6), dtype=np.float32)
        self._cf = np.zeros(6)

    # ------------------------------------------------------------------ gym API

    @property
    def instruction(self) -> str:
        """The task's instruction (the chosen paraphrase)."""
        return self.spec.instructions[self.instruction_index]

    @property
    def instructions(self) -> tuple[str, ...]:
        """All paraphrases of the instruction (the first is the canonical one)."""
        return self.spec.instructions

    @property
    def task_name(self) -> str:
        """``"{suite}/{task name}"``."""
        return f"{self.suite}/{self.spec.name}"

    @property
    def camera_keys(self) -> dict[str, str]:
        """Camera role -> observation key, for the rendered cameras (LIBERO's keys)."""
        roles = {"agentview": "front", "robot0_eye_in_hand": "wrist"}
        return {roles[c]: f"{c}_image" for c in self.cameras}

    @property
    def observation_rates(self) -> dict[str, float]:
        """``robot0_gripper_force_torque``: one reading per physics substep."""
        return {FORCE_TORQUE_KEY: CONTROL_HZ * SUBSTEPS}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Load the seeded initial state ``seed`` (default 0); returns (obs, info)."""
        self._check_open()
        seed = 0 if seed is None else int(seed)
        if options and "instruction_index" in options:
            self.instruction_index = int(options["instruction_index"]) % len(self.spec.instructions)
        self.seed = seed
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        lay = initial_layout(self.spec, seed)
        # Fixtures and plates are static bodies: place them through the model.
        for name, pose in lay.poses.items():
            if name in self.spec.fixtures or (
                name in self.spec.objects and not O.CATALOGUE[self.spec.objects[name]].movable
            ):
                bid = self._body[name]
                m.body_pos[bid] = (pose.x, pose.y, 0.0)
                m.body_quat[bid] = (1.0, 0.0, 0.0, 0.0)
        if self._drawer_q is not None:
            d.qpos[self._drawer_q] = lay.drawer
        if self._knob_q is not None:
            d.qpos[self._knob_q] = lay.knob
        self.held = None
        self._joint_hold = None
        mujoco.mj_kinematics(m, d)
        # Movables: loose ones first, then the ones that start on a movable support.
        order = sorted(self._movables, key=lambda n: lay.poses[n].on in self._movables)
        for name in order:
            pose = lay.poses[name]
            if pose.on is None:
                x, y, z = pose.x, pose.y, 0.0
            else:
                cx, cy, z = self.support_centre(pose.on)
                x, y = cx + pose.x, cy + pose.y
            a = self._qadr[name]
            d.qpos[a : a + 3] = (x, y, z + 0.0005)
            d.qpos[a + 3 : a + 7] = yaw_quat(pose.yaw)
            mujoco.mj_kinematics(m, d)
        if self.robot == "gripper":
            d.mocap_pos[self._mocap] = HOME
            d.mocap_quat[self._mocap] = (1.0, 0.0, 0.0, 0.0)
        else:
            if self._home_q is None:  # the arm's home: TCP at HOME, fingers down
                self._home_q = self._ik(
                    np.array(HOME), np.array([1.0, 0, 0, 0]), np.array(ARM_SEED), iters=200
                )
            d.qpos[self._arm_q] = self._home_q
        for q in self._fingers:
            d.qpos[q] = FINGER_OPEN
        d.ctrl[:] = FINGER_OPEN
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=SETTLE_STEPS)
        if self.robot == "arm":  # the arm holds its pose while the objects settle
            d.qpos[self._arm_q] = self._home_q
            d.qvel[self._arm_v] = 0.0
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
        self._update_visuals()
        self.steps = 0
        self._ft[:] = 0.0  # no control step yet: no readings
        self._success = self.goal.holds(self)
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply one 7-D LIBERO delta action for 1/20 s; returns (obs, reward, terminated,
        truncated, info)."""
        self._check_open()
        if self.seed is None:
            raise EnvError("tabletop: call reset(seed=...) before step()")
        a = np.clip(validate_action(action, 7, env="tabletop"), -1.0, 1.0)
        m, d = self.model, self.data
        p0, q0 = self.tcp_pos(), self.tcp_quat()
        p1 = p0 + POS_SCALE * a[:3]
        for k in range(3):
            p1[k] = min(max(p1[k], WORKSPACE[k][0]), WORKSPACE[k][1])
        rot = ROT_SCALE * a[3:6]
        if a[6] < 0 and self.held is not None:
            self._release()
        # While holding, the fingers keep the width they closed to (a light squeeze), so they
        # neither crush into the welded body nor let go before the gripper is commanded open.
        d.ctrl[:] = self._held_ctrl if self.held is not None else FINGER_OPEN * (1.0 - a[6]) / 2.0
        carried = self.held if self.held in self._qadr else None
        jointed = self.held if self._joint_hold is not None else None
        rotating = bool(np.any(rot))
        if self.robot == "arm":
            qa0 = d.qpos[self._arm_q].copy()
            q1 = quat_mul(quat_from_rotvec(rot), q0)
            qa1 = self._ik(p1, q1 / np.linalg.norm(q1), qa0)
        for k in range(1, SUBSTEPS + 1):
            f = k / SUBSTEPS
            if self.robot == "gripper":
                d.mocap_pos[self._mocap] = p0 + f * (p1 - p0)
                if rotating:
                    q = quat_mul(quat_from_rotvec(f * rot), q0)
                    q = q / np.linalg.norm(q)
                    d.mocap_quat[self._mocap] = q
                else:
                    q = q0
                pos = d.mocap_pos[self._mocap]
            else:  # joint-space interpolation to the IK solution; the arm tracks it exactly
                d.qpos[self._arm_q] = qa0 + f * (qa1 - qa0)
                d.qvel[self._arm_v] = 0.0
                if carried is not None or jointed is not None:
                    mujoco.mj_kinematics(m, d)
                pos, q = d.site_xpos[self._site].copy(), d.xquat[self._grip_body].copy()
            if carried is not None:
                self._carry(carried, pos, q)
            elif jointed is not None and self.held == jointed:
                self._follow(pos, q)
            mujoco.mj_step(m, d)
            self._ft[k - 1] = self._pad_wrench()
        if self.robot == "arm":  # land exactly on the solution (gravity acted for one step)
            d.qpos[self._arm_q] = qa1
            d.qvel[self._arm_v] = 0.0
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)  # the wrist camera moved with the arm
        if a[6] > 0 and self.held is None:
            self._try_grasp()
        self._update_visuals()
        self.steps += 1
        self._success = self.goal.holds(self)
        truncated = self.steps >= self.max_steps and not self._success
        return self._obs(), float(self._success), self._success, truncated, self._info()

    def close(self) -> None:
        """Free the renderer (and its GL context); the env cannot be used afterwards."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._closed = True

    def __enter__(self) -> TabletopEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    # ------------------------------------------------------------------ experts, episodes, defects

    def scripted_demonstrator(self, action_repeat: int = 1) -> Policy:
        """A waypoint policy ``obs -> action`` that solves this task from privileged state.

        Call after ``reset`` (it plans lazily, so one expert object serves one episode).
        ``action_repeat`` > 1 scales its deltas for actions held over that many control steps.
        """
        from sa_moe.plugins.envs.tabletop.scripted import ScriptedDemonstrator

        return ScriptedDemonstrator(self, action_repeat=action_repeat)

    def record(
        self,
        policy: Policy | None = None,
        seed: int = 0,
        max_steps: int | None = None,
        action_repeat: int = 1,
        noop_steps: int = 0,
        stop_on_success: bool = True,
    ) -> Episode:
        """Roll out ``policy`` (default: the scripted expert) from initial state ``seed``.

        Each recorded step holds the observation before the action, the action, the privileged
        state and the progress facts. ``action_repeat=2`` applies each action for two control
        steps (demonstrations at 10 Hz, the 1 s block layout's 10 actions per block).
        ``noop_steps`` first sends LIBERO's no-op ``[0, 0, 0, 0, 0, 0, -1]`` (not recorded).
        """
        if action_repeat < 1:
            raise EnvError(f"tabletop: action_repeat must be >= 1, got {action_repeat}")
        obs, _ = self.reset(seed=seed)
        for _ in range(noop_steps):
            obs, *_ = self.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        pol = (
            policy
            if policy is not None
            else self.scripted_demonstrator(action_repeat=action_repeat)
        )
        limit = self.max_steps if max_steps is None else int(max_steps)
        frames: dict[str, list[np.ndarray]] = {c: [] for c in self.cameras}
        actions, states, facts = [], [], []
        success = self._success
        control = 0
        while control < limit and not (success and stop_on_success):
            for c in self.cameras:
                frames[c].append(obs[f"{c}_image"])
            states.append(self.state())
            facts.append(self.facts())
            act = np.asarray(pol(obs), dtype=np.float64)
            actions.append(act)
            for _ in range(action_repeat):
                obs, _, term, trunc, info = self.step(act)
                control += 1
                success = success or info["success"]
                if (success and stop_on_success) or control >= limit:
                    break
        size = self.image_size or 0
        return Episode(
            env="tabletop",
            task=self.task_name,
            instruction=self.instruction,
            seed=seed,
            frames={
                c: np.stack(v) if v else np.zeros((0, size, size, 3), np.uint8)
                for c, v in frames.items()
            },
            actions=np.stack(actions) if actions else np.zeros((0, 7)),
            states=states,
            facts=facts,
            success=bool(success),
            steps=len(actions),
            control_hz=CONTROL_HZ / action_repeat,
            info={"control_steps": control, "goal": str(self.goal), "final_facts": self.facts()},
        )

    def defective_instructions(
        self, rng: np.random.Generator | int | None = None, per_kind: int = 2
    ) -> list[DefectiveInstruction]:
        """Infeasible instructions for this scene: ``per_kind`` of each kind ("visual",
        "semantic", "motion", "out_of_context"), each with its reason."""
        from sa_moe.plugins.envs.tabletop.defective import defective_instructions

        return defective_instructions(self.spec, np.random.default_rng(rng), per_kind=per_kind)

    def questions(self, facts: dict[str, str] | None = None) -> list[tuple[str, str]]:
        """Context-grounded (question, answer) pairs from progress facts (default: now).

        "where is the black bowl now?" -> "in the gripper", "what are you holding?" -> "the
        black bowl", "is the drawer open?" -> "yes"/"no"/"partly", "is the stove on?". Objects
        whose noun is shared (two black bowls) are left out: the question would be ambiguous.
        """
        facts = self.facts() if facts is None else facts
        nouns = {n: self.noun(n) for n in self._movables}
        counts: dict[str, int] = {}
        for v in nouns.values():
            counts[v] = counts.get(v, 0) + 1
        out = [
            (f"where is {nouns[n]} now?", facts[n])
            for n in self._movables
            if counts[nouns[n]] == 1 and n in facts
        ]
        out.append(("what are you holding?", facts["holding"]))
        if "drawer" in facts:
            yes = {"open": "yes", "closed": "no", "partly open": "partly"}[facts["drawer"]]
            out.append(("is the drawer open?", yes))
        if "stove" in facts:
            out.append(("is the stove on?", "yes" if facts["stove"] == "on" else "no"))
        return out

    # ------------------------------------------------------------------ observations and facts

    def _obs(self) -> dict[str, np.ndarray]:
        d = self.data
        q = self.tcp_quat()
        fl, fr = self._fingers
        vl, vr = self._finger_dofs
        obs = {
            "robot0_eef_pos": self.tcp_pos(),
            "robot0_eef_quat": np.array([q[1], q[2], q[3], q[0]]),
            "robot0_gripper_qpos": np.array([d.qpos[fl], -d.qpos[fr]]),
            "robot0_gripper_qvel": np.array([d.qvel[vl], -d.qvel[vr]]),
        }
        obs[FORCE_TORQUE_KEY] = self._ft.copy()
        if self.robot == "arm":
            obs["robot0_joint_pos"] = d.qpos[self._arm_q].copy()
        if self._renderer is not None:
            for c in self.cameras:
                self._renderer.update_scene(d, camera=c)
                obs[f"{c}_image"] = self._renderer.render()
        return obs

    def _pad_wrench(self) -> np.ndarray:
        """Sum of the finger pads' contact wrenches: force (N) and torque about the grip site."""
        m, d = self.model, self.data
        out = np.zeros(6)
        site = d.site_xpos[self._site]
        for i in range(d.ncon):
            c = d.contact[i]
            if c.geom1 not in self._pad and c.geom2 not in self._pad:
                continue
            mujoco.mj_contactForce(m, d, i, self._cf)
            frame = c.frame.reshape(3, 3)
            f = frame.T @ self._cf[:3]  # contact frame -> world; force on geom2 by geom1
            if c.geom2 not in self._pad:
                f = -f
            out[:3] += f
            out[3:] += np.cross(c.pos - site, f)
        return out

    def _info(self) -> dict[str, Any]:
        return {
            "success": self._success,
            "steps": self.steps,
            "held": self.held,
            "progress": self.goal.progress(self),
        }

    def state(self) -> dict[str, Any]:
        """Privileged state: object poses (x y z qw qx qy qz), drawer opening, knob angle, held."""
        d = self.data
        poses = {n: d.qpos[self._qadr[n] : self._qadr[n] + 7].copy() for n in self._movables}
        return {
            "eef_pos": self.tcp_pos(),
            "eef_quat": self.tcp_quat(),
            "gripper_qpos": np.array([d.qpos[self._fingers[0]], d.qpos[self._fingers[1]]]),
            "objects": poses,
            "drawer": self.drawer_opening(),
            "knob": self.knob_angle(),
            "held": self.held,
        }

    def noun(self, name: str) -> str:
        """What the instructions call an object instance ("the black bowl")."""
        if name == "cabinet_drawer":
            return "the drawer"
        if name == "stove_knob":
            return "the stove knob"
        key = self.spec.objects.get(name, name)
        kind = O.CATALOGUE.get(key) or O.FIXTURES[key]
        return f"the {kind.noun}"

    def location(self, name: str) -> str:
        """Where a movable object is, in words: "in the gripper", "on the plate", "in the drawer",
        "on the table"..."""
        if name == self.held:
            return "in the gripper"
        for c in self._containers():
            if c != name and self.is_in(name, c, at_rest=False):
                return f"in {self.noun(c)}"
        for s in self._supports():
            if s != name and self.is_on(name, s, at_rest=False):
                return f"on {self.noun(s)}"
        if self.bottom_z(name) < 0.01:
            return "on the table"
        return "in the air"

    def facts(self) -> dict[str, str]:
        """Progress facts for context-grounded questions: every object's location, what the
        gripper holds, the drawer and stove states, and the goal terms achieved so far."""
        out = {n: self.location(n) for n in self._movables}
        out["holding"] = self.noun(self.held) if self.held else "nothing"
        if self._drawer_q is not None:
            o = self.drawer_opening()
            out["drawer"] = (
                "open" if o > O.DRAWER_OPEN else "closed" if o < O.DRAWER_CLOSED else "partly open"
            )
        if self._knob_q is not None:
            out["stove"] = "on" if self.knob_angle() > O.KNOB_ON else "off"
        done = [
            str(t) for t, ok in zip(self.goal.terms, self.goal.progress(self), strict=True) if ok
        ]
        out["done"] = " ".join(done) if done else "nothing yet"
        return out

    # ------------------------------------------------------------------ scene queries (predicates)

    def tcp_pos(self) -> np.ndarray:
        """Position of the TCP (between the finger pads) [3]."""
        if self.robot == "gripper":
            return self.data.mocap_pos[self._mocap].copy()
        return self.data.site_xpos[self._site].copy()

    def tcp_quat(self) -> np.ndarray:
        """Orientation of the gripper, w-first quaternion [4] (identity = fingers down)."""
        if self.robot == "gripper":
            return self.data.mocap_quat[self._mocap].copy()
        q = self.data.xquat[self._grip_body].copy()
        return q if q[0] >= 0 else -q

    def _ik(self, pos: np.ndarray, quat: np.ndarray, q0: np.ndarray, iters: int = 12) -> np.ndarray:
        """Damped-least-squares IK of the arm: joint angles [7] putting the TCP at ``pos`` with
        orientation ``quat``, started from ``q0`` and clipped to the joint ranges."""
        m, d = self.model, self._ik_data
        d.qpos[:] = self.data.qpos
        q = np.array(q0, dtype=np.float64)
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        lam2 = 0.05**2
        for _ in range(iters):
            d.qpos[self._arm_q] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            e = np.concatenate(
                [
                    pos - d.site_xpos[self._site],
                    quat_to_rotvec(quat_mul(quat, quat_conj(d.xquat[self._grip_body]))),
                ]
            )
            if np.linalg.norm(e[:3]) < 1e-5 and np.linalg.norm(e[3:]) < 1e-4:
                break
            mujoco.mj_jacSite(m, d, jacp, jacr, self._site)
            J = np.vstack([jacp[:, self._arm_v], jacr[:, self._arm_v]])
            dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), e)
            n = float(np.linalg.norm(dq))
            if n > 0.5:
                dq *= 0.5 / n
            q = np.clip(q + dq, self._arm_range[:, 0], self._arm_range[:, 1])
        return q

    def drawer_opening(self) -> float:
        """Drawer opening [m] (0 shut, 0.14 fully open); 0 when the scene has no cabinet."""
        return float(self.data.qpos[self._drawer_q]) if self._drawer_q is not None else 0.0

    def knob_angle(self) -> float:
        """Stove knob angle [rad] (0 off); 0 when the scene has no stove."""
        return float(self.data.qpos[self._knob_q]) if self._knob_q is not None else 0.0

    def body_pos(self, name: str) -> np.ndarray:
        """World position of a body's frame (a movable's frame is its footprint centre) [3]."""
        return self.data.xpos[self._body[name]].copy()

    def object_yaw(self, name: str) -> float:
        """Yaw of a body [rad]."""
        return quat_yaw(self.data.xquat[self._body[name]])

    @property
    def movables(self) -> list[str]:
        """Names of the free (graspable) objects of the scene."""
        return list(self._movables)

    def bottom_z(self, name: str) -> float:
        """Height of a movable's frame (the centre of its base) [m]."""
        return float(self.data.xpos[self._body[name]][2])

    def _speed(self, name: str) -> float:
        v = self._vadr[name]
        return float(np.linalg.norm(self.data.qvel[v : v + 3]))

    def _supports(self) -> list[str]:
        out = [n for n, k in self.spec.objects.items() if O.CATALOGUE[k].shape in ("plate",)]
        out += [f for f in ("stove", "cabinet") if f in self.spec.fixtures]
        out += [
            n
            for n in self._movables
            if O.CATALOGUE[self.spec.objects[n]].shape in ("box", "cylinder")
        ]
        return out

    def _containers(self) -> list[str]:
        out = [f for f in ("basket",) if f in self.spec.fixtures]
        if "cabinet" in self.spec.fixtures:
            out.append("cabinet_drawer")
        out += [n for n in self._movables if O.CATALOGUE[self.spec.objects[n]].shape == "bowl"]
        return out

    def support_centre(self, support: str) -> tuple[float, float, float]:
        """(x, y, top z) of the middle of a support surface, in world coordinates."""
        if support == "stove":
            p = self.body_pos("stove")
            return p[0] + O.BURNER_POS[0], p[1] + O.BURNER_POS[1], O.STOVE_TOP
        if support == "cabinet":
            p = self.body_pos("cabinet")
            return p[0], p[1], O.CABINET_TOP
        if support == "cabinet_drawer":
            p = self.body_pos("cabinet_drawer")
            return p[0], p[1] + O.DRAWER_INNER_CY, O.DRAWER_FLOOR
        if support == "basket":
            p = self.body_pos("basket")
            return p[0], p[1], O.BASKET_FLOOR
        key = self.spec.objects.get(support)
        if key is None:
            raise EnvError(f"tabletop: {support!r} is not an object of task {self.task_name}")
        kind = O.CATALOGUE[key]
        p = self.body_pos(support)
        if kind.shape == "bowl":
            return p[0], p[1], p[2] + 0.008
        return p[0], p[1], p[2] + kind.height

    def over_region(self, name: str, support: str, xy: np.ndarray, shrink: float = 0.0) -> bool:
        """Is world point ``xy`` [2+] over the surface / interior of ``support``?"""
        cx, cy, _ = self.support_centre(support)
        dx, dy = float(xy[0] - cx), float(xy[1] - cy)
        if support == "stove":
            return math.hypot(dx, dy) <= O.BURNER_RADIUS - shrink
        if support == "cabinet":
            return abs(dx) <= 0.1 - shrink and abs(dy) <= 0.08 - shrink
        if support == "cabinet_drawer":
            return abs(dx) <= O.DRAWER_INNER[0] - shrink and abs(dy) <= O.DRAWER_INNER[1] - shrink
        if support == "basket":
            return abs(dx) <= O.BASKET_INNER[0] - shrink and abs(dy) <= O.BASKET_INNER[1] - shrink
        kind = O.CATALOGUE[self.spec.objects[support]]
        if kind.shape == "plate":
            return math.hypot(dx, dy) <= kind.half[0] * 0.85 - shrink
        if kind.shape == "bowl":
            return math.hypot(dx, dy) <= kind.half[0] - 0.009 - shrink
        if kind.shape == "box":
            yaw = self.object_yaw(support)
            lx = math.cos(yaw) * dx + math.sin(yaw) * dy
            ly = -math.sin(yaw) * dx + math.cos(yaw) * dy
            return abs(lx) <= kind.half[0] - shrink and abs(ly) <= kind.half[1] - shrink
        return math.hypot(dx, dy) <= kind.half[0] * 0.95 - shrink

    def _resolve(self, name: str, role: str) -> None:
        if name not in self._body and name not in self.spec.objects:
            raise EnvError(f"tabletop: unknown {role} {name!r} in task {self.task_name}")

    def is_on(self, obj: str, support: str, at_rest: bool = True) -> bool:
        """``obj`` rests on ``support``: over its surface, bottom at its top height, not held."""
        self._resolve(obj, "object")
        self._resolve(support, "support")
        if obj == self.held or obj == support or obj not in self._qadr:
            return False
        if support in self._qadr and support == self.held:
            return False
        p = self.body_pos(obj)
        _, _, top = self.support_centre(support)
        if not (top - 0.012 <= p[2] <= top + 0.02):
            return False
        if at_rest and self._speed(obj) > 0.15:
            return False
        return self.over_region(obj, support, p)

    def is_in(self, obj: str, container: str, at_rest: bool = True) -> bool:
        """``obj`` rests inside ``container`` (basket, drawer or bowl): its centre over the
        interior, its bottom below the rim, not held."""
        self._resolve(obj, "object")
        self._resolve(container, "container")
        if obj == self.held or obj == container or obj not in self._qadr:
            return False
        if container in self._qadr and container == self.held:
            return False
        centre = self.data.site_xpos[self.model.site(f"{obj}_site").id]
        bottom = self.bottom_z(obj)
        _, _, floor = self.support_centre(container)
        if container == "basket":
            rim = O.BASKET_RIM
        elif container == "cabinet_drawer":
            rim = O.DRAWER_WALL_TOP
        else:
            rim = floor - 0.008 + O.CATALOGUE[self.spec.objects[container]].height
        if not (floor - 0.01 <= bottom <= rim - 0.015):
            return False
        if at_rest and self._speed(obj) > 0.15:
            return False
        return self.over_region(obj, container, centre)

    def is_open(self, thing: str) -> bool:
        """The drawer is open (beyond 0.10 m)."""
        self._resolve(thing, "articulated object")
        return self.drawer_opening() > O.DRAWER_OPEN

    def is_closed(self, thing: str) -> bool:
        """The drawer is shut (below 0.012 m)."""
        self._resolve(thing, "articulated object")
        return self.drawer_opening() < O.DRAWER_CLOSED

    def is_turned_on(self, thing: str) -> bool:
        """The stove knob is turned past 0.8 rad."""
        self._resolve(thing, "articulated object")
        return self.knob_angle() > O.KNOB_ON

    def is_turned_off(self, thing: str) -> bool:
        """The stove knob is below 0.25 rad."""
        self._resolve(thing, "articulated object")
        return self.knob_angle() < O.KNOB_OFF

    # ------------------------------------------------------------------ grasping

    def _try_grasp(self) -> None:
        d, m = self.data, self.model
        n = d.ncon
        if n == 0:
            return
        g1 = d.contact.geom1[:n]
        g2 = d.contact.geom2[:n]
        touching: list[set[int]] = [set(), set()]
        for i, pad in enumerate(self._pad):
            other = np.concatenate([g2[g1 == pad], g1[g2 == pad]])
            touching[i] = {int(m.geom_bodyid[g]) for g in other}
        both = touching[0] & touching[1]
        for bid in sorted(both):
            if bid in self._graspable_body:
                self._grasp(self._graspable_body[bid])
                return

    def _grasp(self, name: str) -> None:
        d, m = self.data, self.model
        g, b = self._grip_body, self._body[name]
        R1 = d.xmat[g].reshape(3, 3)
        rel_p = R1.T @ (d.xpos[b] - d.xpos[g])
        rel_q = quat_mul(quat_conj(d.xquat[g]), d.xquat[b])
        if name in self._qadr:
            # A free object is carried kinematically (exactly with the gripper): a soft weld
            # lags by centimetres at 0.8 m/s and the pads then bite into the object.
            self._carry_rel = (rel_p, rel_q)
        else:  # the drawer / the knob follow the gripper along their joint
            j = m.joint("cabinet_drawer_slide" if name == "cabinet_drawer" else "stove_knob_hinge")
            qa, va = int(m.jnt_qposadr[j.id]), int(m.jnt_dofadr[j.id])
            self._joint_hold = (
                qa,
                va,
                float(d.qpos[qa]),
                self.tcp_pos(),
                quat_yaw(self.tcp_quat()),
                tuple(m.jnt_range[j.id]),
            )
            self._joint_last = float(d.qpos[qa])
        self.held = name
        self._held_ctrl = np.array([max(d.qpos[q] - 0.002, 0.0) for q in self._fingers])

    def _carry(self, name: str, pos: np.ndarray, quat: np.ndarray) -> None:
        rel_p, rel_q = self._carry_rel
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, quat)
        a = self._qadr[name]
        self.data.qpos[a : a + 3] = pos + R.reshape(3, 3) @ rel_p
        self.data.qpos[a + 3 : a + 7] = quat_mul(quat, rel_q)
        v = self._vadr[name]
        self.data.qvel[v : v + 6] = 0.0

    def _follow(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """Move the held drawer (along -y) or knob (about z) with the gripper, within the
        joint's range; the grasp slips when the gripper leaves the handle or pulls past a stop."""
        qa, va, v0, p0, yaw0, (lo, hi) = self._joint_hold
        if self.held == "cabinet_drawer":
            v = v0 - float(pos[1] - p0[1])
            off = math.hypot(float(pos[0] - p0[0]), float(pos[2] - p0[2]))
        else:
            dyaw = quat_yaw(quat) - yaw0
            v = v0 + (dyaw + math.pi) % (2 * math.pi) - math.pi
            off = float(np.linalg.norm(pos - p0))
        vc = min(max(v, lo), hi)
        if off > 0.02 or abs(v - vc) > 0.02:
            self._release()
            return
        # Start the step from the last commanded value with the velocity that reaches ``vc``: the
        # joint lands on the command, and what rests in the drawer rides along by friction.
        self.data.qpos[qa] = self._joint_last
        self.data.qvel[va] = (vc - self._joint_last) / self.model.opt.timestep
        self._joint_last = vc

    def _release(self) -> None:
        self.held = None
        self._joint_hold = None

    def _update_visuals(self) -> None:
        if self._burner is not None:
            on = self.knob_angle() > O.KNOB_ON
            self.model.geom_rgba[self._burner] = (
                (0.9, 0.15, 0.05, 1.0) if on else (0.3, 0.3, 0.3, 1.0)
            )

    def _check_open(self) -> None:
        if self._closed:
            raise EnvError("tabletop: env is closed; create a new TabletopEnv")
