"""MJCF generation for a task's scene: table, fixtures, objects, a floating parallel gripper and two
cameras, with shadows and multisampling off (rendering in well under a millisecond per frame)."""

from __future__ import annotations

import numpy as np

from sa_moe.plugins.envs.tabletop.objects import (
    CATALOGUE,
    basket_body_xml,
    cabinet_body_xml,
    movable_body_xml,
    plate_body_xml,
    stove_body_xml,
)
from sa_moe.plugins.envs.tabletop.suites import TaskSpec

# Coarse tessellation (MuJoCo's defaults are 28 / 16 / 4): a software rasteriser spends most of a
# 128 px frame on vertices, and 16 slices still draw round bowls and plates; 4x faster per frame.
NUMSLICES, NUMSTACKS, NUMQUADS = 16, 2, 1
TIMESTEP = 0.01  # physics step [s]: 5 substeps per 20 Hz control step
CONTROL_HZ = 20.0  # LIBERO's control rate
SUBSTEPS = int(round(1.0 / (CONTROL_HZ * TIMESTEP)))
FINGER_OPEN = 0.06  # opening of each finger from the centre line [m]
PAD_HALF = (0.003, 0.012, 0.02)
HOME = (0.0, 0.02, 0.25)  # gripper start (TCP) [m]
AGENTVIEW_POS = (0.0, -0.78, 0.62)
AGENTVIEW_TARGET = (0.0, 0.03, 0.0)


def _look_at_xyaxes(pos: tuple[float, float, float], target: tuple[float, float, float]) -> str:
    """MJCF ``xyaxes`` of a camera at ``pos`` looking at ``target`` with the world x axis level."""
    f = np.asarray(target, float) - np.asarray(pos, float)
    z = -f / np.linalg.norm(f)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return " ".join(f"{v:.5f}" for v in (*x, *y))


def gripper_xml(mocap: bool = True, pos: str | None = None, quat: str = "1 0 0 0") -> str:
    """The parallel gripper; its frame origin is the TCP (between the pads), fingers along -z.

    ``mocap=True``: a floating mocap body (the default robot). Otherwise a plain body to mount on
    the arm's flange at ``pos``/``quat``. Two slide-jointed fingers close along the gripper's x
    axis; only the pads collide (the palm and stems are visual), so the gripper can reach into
    drawers and baskets.
    """
    px, py, pz = PAD_HALF
    eye = _look_at_xyaxes((0.0, -0.055, 0.075), (0.0, 0.0, -0.05))
    fingers = []
    for side, sign in (("left", -1.0), ("right", 1.0)):
        fingers.append(
            f'<body name="finger_{side}" pos="0 0 0">'
            f'<joint name="finger_{side}_slide" type="slide" axis="{sign} 0 0" range="0 {FINGER_OPEN}" '
            f'damping="40" armature="0.01"/>'
            f'<geom name="pad_{side}" type="box" size="{px} {py} {pz}" pos="{sign * px} 0 0" '
            f'rgba="0.25 0.25 0.28 1" friction="1.5 0.01 0.001" mass="0.03"/>'
            f'<geom type="box" size="{px} 0.008 0.006" pos="{sign * px} 0 {pz + 0.006}" '
            f'rgba="0.6 0.6 0.62 1" contype="0" conaffinity="0" mass="0.005"/>'
            f"</body>"
        )
    where = (
        f'mocap="true" pos="{HOME[0]} {HOME[1]} {HOME[2]}"'
        if mocap
        else f'pos="{pos}" quat="{quat}"'
    )
    return (
        f'<body name="gripper" {where}>'
        f'<site name="grip_site" size="0.004" rgba="1 0 0 0"/>'
        f'<geom type="box" size="0.072 0.014 0.008" pos="0 0 {pz + 0.02}" rgba="0.6 0.6 0.62 1" '
        f'contype="0" conaffinity="0"/>'
        f'<geom type="cylinder" size="0.02 0.03" pos="0 0 {pz + 0.058}" rgba="0.85 0.85 0.87 1" '
        f'contype="0" conaffinity="0"/>'
        f'<camera name="robot0_eye_in_hand" pos="0 -0.055 0.075" xyaxes="{eye}" fovy="75"/>'
        f"{''.join(fingers)}</body>"
    )


# The optional 7-DoF arm (Panda-like layout, primitives only): base behind the table, joints
# yaw / pitch / roll / pitch (elbow) / roll / pitch (wrist) / roll (flange).
ARM_BASE = (0.0, 0.47, 0.0)
ARM_SHOULDER = 0.34
ARM_UPPER = 0.44
ARM_FORE = 0.44
ARM_FLANGE = 0.08  # wrist pitch axis -> flange
ARM_TCP = 0.1  # flange -> TCP (between the pads)
ARM_JOINTS = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7")
ARM_RANGES = (
    (-2.9, 2.9),
    (-1.8, 1.8),
    (-2.9, 2.9),
    (0.0, 3.05),
    (-2.9, 2.9),
    (-2.6, 2.6),
    (-2.9, 2.9),
)
ARM_SEED = (0.0, 0.45, 0.0, 1.9, 0.0, 0.8, 0.0)  # elbow up, reaching over the table


def arm_xml() -> str:
    """A 7-DoF arm with the gripper on its flange. Its links are visual (the pads collide); the
    env sets the joints from damped-least-squares IK every physics step."""
    grey, white = "0.55 0.56 0.6 1", "0.9 0.9 0.92 1"
    vis = 'contype="0" conaffinity="0" mass="0.3"'
    axes = ("0 0 1", "1 0 0", "0 0 1", "1 0 0", "0 0 1", "1 0 0", "0 0 1")
    offs = (
        (0, 0, ARM_SHOULDER),
        (0, 0, 0),
        (0, 0, 0),
        (0, 0, ARM_UPPER),
        (0, 0, 0),
        (0, 0, ARM_FORE),
        (0, 0, 0),
    )
    links = (
        f'<geom type="capsule" fromto="0 0 0 0 0 0.001" size="0.055" rgba="{white}" {vis}/>',
        f'<geom type="sphere" size="0.055" rgba="{grey}" {vis}/>',
        f'<geom type="capsule" fromto="0 0 0 0 0 {ARM_UPPER}" size="0.045" rgba="{white}" {vis}/>',
        f'<geom type="sphere" size="0.045" rgba="{grey}" {vis}/>',
        f'<geom type="capsule" fromto="0 0 0 0 0 {ARM_FORE}" size="0.04" rgba="{white}" {vis}/>',
        f'<geom type="sphere" size="0.038" rgba="{grey}" {vis}/>',
        f'<geom type="cylinder" fromto="0 0 0 0 0 {ARM_FLANGE}" size="0.032" rgba="{white}" {vis}/>',
    )
    xml = ""
    for i in range(6, -1, -1):
        lo, hi = ARM_RANGES[i]
        inner = (
            xml
            if xml
            else gripper_xml(mocap=False, pos=f"0 0 {ARM_FLANGE + ARM_TCP}", quat="0 1 0 0")
        )
        o = offs[i]
        xml = (
            f'<body name="link{i + 1}" pos="{o[0]} {o[1]} {o[2]}" gravcomp="1">'
            f'<joint name="{ARM_JOINTS[i]}" type="hinge" axis="{axes[i]}" range="{lo} {hi}" '
            f'damping="1" armature="0.05"/>{links[i]}{inner}</body>'
        )
    bx, by, bz = ARM_BASE
    return (
        f'<body name="arm_base" pos="{bx} {by} {bz}">'
        f'<geom type="cylinder" size="0.08 0.12" pos="0 0 -0.12" rgba="{grey}" contype="0" '
        f'conaffinity="0"/>{xml}</body>'
    )


def scene_xml(spec: TaskSpec, offscreen: int = 256, robot: str = "gripper") -> str:
    """The MJCF of ``spec``'s scene. Fixtures sit at the origin; the env moves them per layout."""
    bodies: list[str] = []
    for f in spec.fixtures:
        bodies.append(
            {"cabinet": cabinet_body_xml, "stove": stove_body_xml, "basket": basket_body_xml}[f](f)
        )
    movables = []
    for name, key in spec.objects.items():
        kind = CATALOGUE[key]
        if kind.movable:
            bodies.append(movable_body_xml(name, kind))
            movables.append(name)
        else:
            bodies.append(plate_body_xml(name, kind))
    excludes = ['<exclude body1="finger_left" body2="finger_right"/>']
    if "cabinet" in spec.fixtures:
        excludes.append('<exclude body1="cabinet" body2="cabinet_drawer"/>')
    if "stove" in spec.fixtures:
        excludes.append('<exclude body1="stove" body2="stove_knob"/>')
    av = _look_at_xyaxes(AGENTVIEW_POS, AGENTVIEW_TARGET)
    legs = "".join(
        f'<geom type="box" size="0.025 0.025 0.38" pos="{x} {y} -0.43" rgba="0.35 0.22 0.1 1" '
        f'contype="0" conaffinity="0"/>'
        for x in (-0.42, 0.42)
        for y in (-0.32, 0.32)
    )
    return f"""<mujoco model="tabletop_{spec.suite}_{spec.name}">
<compiler angle="radian" autolimits="true"/>
<option timestep="{TIMESTEP}" integrator="implicitfast" cone="pyramidal" iterations="30" ls_iterations="10"/>
<visual>
  <quality shadowsize="0" offsamples="0" numslices="{NUMSLICES}" numstacks="{NUMSTACKS}" numquads="{NUMQUADS}"/>
  <global offwidth="{offscreen}" offheight="{offscreen}"/>
  <headlight ambient="0.45 0.45 0.45" diffuse="0.45 0.45 0.45" specular="0 0 0"/>
  <map znear="0.01"/>
</visual>
<default><geom friction="1.0 0.005 0.0001" solref="0.008 1" condim="3"/></default>
<worldbody>
  <light directional="true" pos="0 -0.5 2" dir="0 0.3 -1" castshadow="false" diffuse="0.4 0.4 0.4"/>
  <geom name="floor" type="box" size="3 3 0.01" pos="0 0 -0.82" rgba="0.32 0.33 0.36 1"/>
  <geom name="table" type="box" size="0.45 0.35 0.025" pos="0 0 -0.025" rgba="0.72 0.56 0.38 1"/>
  {legs}
  <camera name="agentview" pos="{AGENTVIEW_POS[0]} {AGENTVIEW_POS[1]} {AGENTVIEW_POS[2]}" xyaxes="{av}" fovy="45"/>
  {"".join(bodies)}
  {gripper_xml() if robot == "gripper" else arm_xml()}
</worldbody>
<contact>{"".join(excludes)}</contact>
<actuator>
  <position name="finger_left" joint="finger_left_slide" kp="1000" ctrlrange="0 {FINGER_OPEN}" forcerange="-20 20"/>
  <position name="finger_right" joint="finger_right_slide" kp="1000" ctrlrange="0 {FINGER_OPEN}" forcerange="-20 20"/>
</actuator>
</mujoco>"""
