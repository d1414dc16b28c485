"""The play table scene, generated in code: a CALVIN-like desk (drawer, sliding door over a shelf,
button with an LED, switch with a lightbulb), three coloured blocks and a floating two-finger
gripper driven by a fixed constraint, all in one PyBullet ``DIRECT`` client.

Frame: x to the right when facing the table, y away from the robot, z up; the table top is at
z = 0. Joint conventions follow CALVIN: the slider (``base__slide``) grows to the left, the drawer
(``base__drawer``) grows when it opens, push right is +x.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet as p

BLOCKS = ("red", "blue", "pink")
BLOCK_RGBA = {
    "red": (0.85, 0.1, 0.1, 1),
    "blue": (0.1, 0.25, 0.85, 1),
    "pink": (0.95, 0.45, 0.7, 1),
}
# half extents (x, y, z); square in xy so a grasp works at any multiple of 90 degrees of yaw
BLOCK_HALF = {
    "red": (0.025, 0.025, 0.025),
    "blue": (0.0225, 0.0225, 0.03),
    "pink": (0.0275, 0.0275, 0.02),
}
BLOCK_MASS = 0.08

TIME_STEP = 1.0 / 240.0
ACTION_REPEAT = 8  # 240 Hz physics / 8 = CALVIN's 30 Hz control
CONTROL_HZ = 1.0 / (TIME_STEP * ACTION_REPEAT)

# table-top layout (metres)
TABLE_X, TABLE_Y = (-0.55, 0.55), (-0.20, 0.40)
BLOCK_AREA_X, BLOCK_AREA_Y = (-0.20, 0.20), (-0.12, 0.08)
DRAWER_X = (-0.24, 0.24)  # outer width of the drawer
DRAWER_FLOOR_Z = -0.12  # top of the drawer floor
DRAWER_DEPTH = 0.22
DRAWER_OPEN, DRAWER_CLOSED = 0.20, 0.0
DRAWER_LIMIT = 0.22
HANDLE_Z = -0.09
HANDLE_GAP = 0.06  # from the drawer front face to the inner face of the handle bar
CAB_X, CAB_Y = (-0.32, 0.32), (0.20, 0.40)
PLANK_TOP = 0.05
CAB_TOP = 0.23  # underside of the cabinet cover
SLIDER_LEFT, SLIDER_RIGHT = 0.29, 0.01  # joint values of the two symbolic slider states
SLIDER_LIMIT = 0.30
DOOR_Y = 0.19  # door plane (centre), in front of the cabinet
DOOR_Z = (0.055, 0.225)
KNOB_Z = 0.12
SWITCH_XY = (-0.45, -0.02)  # knob position at q = 0; the knob slides along +y
SWITCH_LIMIT, SWITCH_ON = 0.06, 0.03
BUTTON_XY = (0.45, 0.0)
BUTTON_TOP = 0.04
BUTTON_LIMIT, BUTTON_PRESSED, BUTTON_RELEASED = 0.015, 0.010, 0.004
# joint friction (N): the drawer and the door run on smooth rails and coast a few cm after a push
# (so a subtask that ends at CALVIN's threshold still leaves them nearly at their end); the
# switch is stiff
JOINT_FRICTION = {"base__drawer": 0.3, "base__slide": 0.3, "base__switch": 2.0}
LIGHTBULB_POS = (0.22, 0.32, 0.275)
LED_POS = (0.45, 0.07, 0.006)

# gripper (link frame = TCP, local +z = approach direction, fingers close along local y)
FINGER_LIMIT = 0.04
FINGER_FORCE = 40.0
GRIPPER_FORCE = 400.0
DOWN_RPY = (math.pi, 0.0, 0.0)  # TCP pointing down, as CALVIN's Panda
WORKSPACE_LO = np.array([-0.55, -0.50, -0.11])
WORKSPACE_HI = np.array([0.55, 0.42, 0.45])


def _box(half: tuple[float, float, float], xyz: tuple[float, float, float], rgba=None) -> str:
    size = " ".join(f"{2 * h:.4f}" for h in half)
    origin = f'<origin xyz="{xyz[0]:.4f} {xyz[1]:.4f} {xyz[2]:.4f}"/>'
    geom = f'<geometry><box size="{size}"/></geometry>'
    out = f"<collision>{origin}{geom}</collision>"
    if rgba is not None:
        col = " ".join(f"{c:.3f}" for c in rgba)
        out += f'<visual>{origin}{geom}<material name="m{abs(hash((half, xyz))) % 10**8}"><color rgba="{col}"/></material></visual>'
    return out


def _box_lo_hi(lo, hi, rgba=None) -> str:
    half = tuple((h - low) / 2 for low, h in zip(lo, hi, strict=True))
    ctr = tuple((h + low) / 2 for low, h in zip(lo, hi, strict=True))
    return _box(half, ctr, rgba)


def _inertial(mass: float) -> str:
    return (
        f'<inertial><origin xyz="0 0 0"/><mass value="{mass}"/>'
        '<inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>'
    )


def table_urdf() -> str:
    """URDF text of the play table (a fixed base with the drawer, door, switch, button, lights)."""
    wood, cab, dark, metal = (
        (0.62, 0.47, 0.32, 1),
        (0.78, 0.72, 0.62, 1),
        (0.25, 0.25, 0.28, 1),
        (0.6, 0.6, 0.62, 1),
    )
    base = [
        _box_lo_hi((TABLE_X[0], TABLE_Y[0], -0.03), (TABLE_X[1], TABLE_Y[1], 0.0), wood),
        # legs (visual + collision, far from everything)
        *(
            _box_lo_hi((x - 0.02, y - 0.02, -0.75), (x + 0.02, y + 0.02, -0.03), wood)
            for x in (-0.52, 0.52)
            for y in (-0.17, 0.37)
        ),
        # cabinet: side walls, back wall, cover
        _box_lo_hi((CAB_X[0], CAB_Y[0], 0.0), (CAB_X[0] + 0.02, CAB_Y[1], CAB_TOP), cab),
        _box_lo_hi((CAB_X[1] - 0.02, CAB_Y[0], 0.0), (CAB_X[1], CAB_Y[1], CAB_TOP), cab),
        _box_lo_hi((CAB_X[0], CAB_Y[1] - 0.02, 0.0), (CAB_X[1], CAB_Y[1], CAB_TOP), cab),
        _box_lo_hi((CAB_X[0], CAB_Y[0], CAB_TOP), (CAB_X[1], CAB_Y[1], CAB_TOP + 0.02), cab),
        # lamp socket on the cover
        _box_lo_hi(
            (LIGHTBULB_POS[0] - 0.02, LIGHTBULB_POS[1] - 0.02, CAB_TOP + 0.02),
            (LIGHTBULB_POS[0] + 0.02, LIGHTBULB_POS[1] + 0.02, LIGHTBULB_POS[2] - 0.02),
            dark,
        ),
        # switch rail and button housing
        _box_lo_hi(
            (SWITCH_XY[0] - 0.04, SWITCH_XY[1] - 0.05, 0.0),
            (SWITCH_XY[0] + 0.04, SWITCH_XY[1] + 0.12, 0.008),
            dark,
        ),
        _box_lo_hi(
            (BUTTON_XY[0] - 0.04, BUTTON_XY[1] - 0.04, 0.0),
            (BUTTON_XY[0] + 0.04, BUTTON_XY[1] + 0.04, 0.02),
            dark,
        ),
    ]
    hx = (DRAWER_X[1] - DRAWER_X[0]) / 2
    drawer = [  # drawer link frame: front face centre at the handle height, closed position
        _box_lo_hi(
            (-hx, 0.0, DRAWER_FLOOR_Z - 0.01 - HANDLE_Z),
            (hx, DRAWER_DEPTH, DRAWER_FLOOR_Z - HANDLE_Z),
            wood,
        ),  # floor
        _box_lo_hi(
            (-hx, 0.0, DRAWER_FLOOR_Z - HANDLE_Z),
            (hx, 0.012, -0.035 - HANDLE_Z),
            (0.55, 0.4, 0.27, 1),
        ),  # front
        _box_lo_hi(
            (-hx, DRAWER_DEPTH - 0.01, DRAWER_FLOOR_Z - HANDLE_Z),
            (hx, DRAWER_DEPTH, -0.045 - HANDLE_Z),
            wood,
        ),
        _box_lo_hi(
            (-hx, 0.0, DRAWER_FLOOR_Z - HANDLE_Z),
            (-hx + 0.01, DRAWER_DEPTH, -0.045 - HANDLE_Z),
            wood,
        ),
        _box_lo_hi(
            (hx - 0.01, 0.0, DRAWER_FLOOR_Z - HANDLE_Z), (hx, DRAWER_DEPTH, -0.045 - HANDLE_Z), wood
        ),
        # handle: two posts and a bar, leaving a HANDLE_GAP slot for the fingers
        _box_lo_hi((-0.07, -HANDLE_GAP, -0.012), (-0.055, 0.0, 0.012), metal),
        _box_lo_hi((0.055, -HANDLE_GAP, -0.012), (0.07, 0.0, 0.012), metal),
        _box_lo_hi((-0.07, -HANDLE_GAP - 0.012, -0.012), (0.07, -HANDLE_GAP, 0.012), metal),
    ]
    door_hx = (CAB_X[1] - 0.02) / 2  # the door covers half of the cabinet opening
    door = [
        _box_lo_hi(
            (-door_hx, -0.005, DOOR_Z[0] - KNOB_Z),
            (door_hx, 0.005, DOOR_Z[1] - KNOB_Z),
            (0.35, 0.42, 0.5, 1),
        ),
        _box_lo_hi((-0.015, -0.04, -0.03), (0.015, -0.005, 0.03), metal),  # knob
    ]
    plank = [
        _box_lo_hi(
            (CAB_X[0] + 0.02, CAB_Y[0], 0.0),
            (CAB_X[1] - 0.02, CAB_Y[1] - 0.02, PLANK_TOP),
            (0.7, 0.6, 0.45, 1),
        )
    ]
    switch = [_box_lo_hi((-0.015, -0.0125, 0.008), (0.015, 0.0125, 0.055), (0.92, 0.92, 0.9, 1))]
    button = [
        _box_lo_hi((-0.025, -0.025, 0.02 - BUTTON_TOP), (0.025, 0.025, 0.0), (0.15, 0.15, 0.15, 1))
    ]
    bulb = '<visual><geometry><sphere radius="0.025"/></geometry><material name="bulb"><color rgba="0.35 0.35 0.3 1"/></material></visual>'
    bulb += '<collision><geometry><sphere radius="0.025"/></geometry></collision>'
    led = '<visual><geometry><box size="0.03 0.02 0.012"/></geometry><material name="led"><color rgba="0.1 0.25 0.1 1"/></material></visual>'

    def link(name: str, body: str, mass: float) -> str:
        return f'<link name="{name}">{_inertial(mass)}{body}</link>'

    def joint(name, kind, child, xyz, axis=None, limit=None) -> str:
        out = (
            f'<joint name="{name}" type="{kind}"><parent link="base_link"/><child link="{child}"/>'
        )
        out += f'<origin xyz="{xyz[0]:.4f} {xyz[1]:.4f} {xyz[2]:.4f}"/>'
        if axis is not None:
            out += f'<axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>'
        if limit is not None:
            out += f'<limit lower="0" upper="{limit}" effort="1000" velocity="2"/>'
        return out + "</joint>"

    parts = [
        '<?xml version="1.0"?><robot name="table">',
        link("base_link", "".join(base), 0.0),
        link("plank_link", "".join(plank), 0.0),
        link("drawer_link", "".join(drawer), 0.5),
        link("slide_link", "".join(door), 0.5),
        link("switch_link", "".join(switch), 0.05),
        link("button_link", "".join(button), 0.05),
        link("light_link", bulb, 0.0),
        link("led_link", led, 0.0),
        joint("base__plank", "fixed", "plank_link", (0, 0, 0)),
        joint(
            "base__drawer",
            "prismatic",
            "drawer_link",
            (0, TABLE_Y[0], HANDLE_Z),
            (0, -1, 0),
            DRAWER_LIMIT,
        ),
        joint(
            "base__slide",
            "prismatic",
            "slide_link",
            (door_hx, DOOR_Y, KNOB_Z),
            (-1, 0, 0),
            SLIDER_LIMIT,
        ),
        joint(
            "base__switch",
            "prismatic",
            "switch_link",
            (SWITCH_XY[0], SWITCH_XY[1], 0),
            (0, 1, 0),
            SWITCH_LIMIT,
        ),
        joint(
            "base__button",
            "prismatic",
            "button_link",
            (BUTTON_XY[0], BUTTON_XY[1], BUTTON_TOP),
            (0, 0, -1),
            BUTTON_LIMIT,
        ),
        joint("base__light", "fixed", "light_link", LIGHTBULB_POS),
        joint("base__led", "fixed", "led_link", LED_POS),
        "</robot>",
    ]
    return "".join(parts)


def gripper_urdf() -> str:
    """URDF text of the floating gripper: a palm (base, frame = TCP) and two prismatic fingers."""
    grey, finger = (0.3, 0.3, 0.32, 1), (0.55, 0.55, 0.58, 1)
    palm = _box((0.015, 0.06, 0.015), (0.0, 0.0, -0.065), grey)
    fl = _box((0.02, 0.005, 0.0325), (0.0, 0.005, -0.0175), finger)
    fr = _box((0.02, 0.005, 0.0325), (0.0, -0.005, -0.0175), finger)
    return (
        '<?xml version="1.0"?><robot name="gripper">'
        f'<link name="tcp">{_inertial(1.0)}{palm}</link>'
        f'<link name="finger_left">{_inertial(0.05)}{fl}</link>'
        f'<link name="finger_right">{_inertial(0.05)}{fr}</link>'
        '<joint name="finger_joint_left" type="prismatic"><parent link="tcp"/><child link="finger_left"/>'
        f'<origin xyz="0 0 0"/><axis xyz="0 1 0"/><limit lower="0" upper="{FINGER_LIMIT}" effort="100" velocity="1"/></joint>'
        '<joint name="finger_joint_right" type="prismatic"><parent link="tcp"/><child link="finger_right"/>'
        f'<origin xyz="0 0 0"/><axis xyz="0 -1 0"/><limit lower="0" upper="{FINGER_LIMIT}" effort="100" velocity="1"/></joint>'
        "</robot>"
    )


@dataclass
class SceneIds:
    """PyBullet ids of everything in the scene (body uids and link indices)."""

    client: int
    table: int
    gripper: int
    constraint: int
    blocks: dict[str, int]
    links: dict[str, int]  # table link name -> link index (base_link = -1)
    joints: dict[str, int]  # table joint name -> joint index
    robot: str = "floating"
    fingers: tuple[int, int] = (0, 1)  # finger joint indices of the robot body
    arm: tuple[int, ...] = ()  # arm joint indices (the Panda's 7; none for the floating gripper)
    tcp_link: int = -1  # link whose frame is the TCP (-1: the base, i.e. the floating gripper)


def build_scene(client: int, robot: str = "floating") -> SceneIds:
    """Load the table, the robot and the blocks into ``client`` (a fresh DIRECT client). robot:
    ``"floating"`` (the constraint-driven two-finger gripper) or ``"panda"`` (pybullet_data's
    Franka Panda on a pedestal in front of the table, driven by inverse kinematics)."""
    p.resetSimulation(physicsClientId=client)
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    p.setTimeStep(TIME_STEP, physicsClientId=client)
    p.setPhysicsEngineParameter(numSolverIterations=50, physicsClientId=client)
    with tempfile.TemporaryDirectory() as tmp:
        paths = {}
        for name, text in (("table", table_urdf()), ("gripper", gripper_urdf())):
            paths[name] = os.path.join(tmp, f"{name}.urdf")
            with open(paths[name], "w") as f:  # one element per line: PyBullet's XML parser
                f.write(text.replace("><", ">\n<"))  # chokes on very long lines
        table = p.loadURDF(paths["table"], useFixedBase=True, physicsClientId=client)
        gripper = p.loadURDF(
            paths["gripper"],
            basePosition=(0, -0.1, 0.3),
            baseOrientation=p.getQuaternionFromEuler(DOWN_RPY),
            physicsClientId=client,
        )
    links, joints = {"base_link": -1}, {}
    for j in range(p.getNumJoints(table, physicsClientId=client)):
        info = p.getJointInfo(table, j, physicsClientId=client)
        joints[info[1].decode()] = j
        links[info[12].decode()] = j
    for link in links.values():  # wood on wood: blocks slide a few cm after a flick
        p.changeDynamics(table, link, lateralFriction=0.4, physicsClientId=client)
    for name, force in JOINT_FRICTION.items():  # joint friction: a zero-velocity motor
        p.setJointMotorControl2(
            table,
            joints[name],
            p.VELOCITY_CONTROL,
            targetVelocity=0,
            force=force,
            physicsClientId=client,
        )
    blocks = {}
    for name in BLOCKS:
        col = p.createCollisionShape(
            p.GEOM_BOX, halfExtents=BLOCK_HALF[name], physicsClientId=client
        )
        vis = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=BLOCK_HALF[name],
            rgbaColor=BLOCK_RGBA[name],
            physicsClientId=client,
        )
        uid = p.createMultiBody(
            BLOCK_MASS, col, vis, basePosition=(0, 0, 0.5), physicsClientId=client
        )
        p.changeDynamics(
            uid,
            -1,
            lateralFriction=1.0,
            spinningFriction=0.001,
            rollingFriction=0.0,
            physicsClientId=client,
        )
        blocks[name] = uid
    if robot == "panda":
        p.removeBody(gripper, physicsClientId=client)
        return _add_panda(client, table, blocks, links, joints)
    for j in range(p.getNumJoints(gripper, physicsClientId=client)):
        p.changeDynamics(gripper, j, lateralFriction=1.5, physicsClientId=client)
    p.changeDynamics(gripper, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
    cid = p.createConstraint(
        gripper,
        -1,
        -1,
        -1,
        p.JOINT_FIXED,
        (0, 0, 0),
        (0, 0, 0),
        (0, -0.1, 0.3),
        childFrameOrientation=p.getQuaternionFromEuler(DOWN_RPY),
        physicsClientId=client,
    )
    return SceneIds(client, table, gripper, cid, blocks, links, joints)


PANDA_BASE = (0.0, -0.5, 0.05)  # on a pedestal past the table's front edge, above the drawer
PANDA_REST = (0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785)


def _add_panda(client: int, table: int, blocks: dict, links: dict, joints: dict) -> SceneIds:
    import pybullet_data

    path = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
    uid = p.loadURDF(path, PANDA_BASE, useFixedBase=True, physicsClientId=client)
    names = {
        p.getJointInfo(uid, j, physicsClientId=client)[1].decode(): j
        for j in range(p.getNumJoints(uid, physicsClientId=client))
    }
    arm = tuple(names[f"panda_joint{i}"] for i in range(1, 8))
    fingers = (names["panda_finger_joint1"], names["panda_finger_joint2"])
    for j, q in zip(arm, PANDA_REST, strict=True):
        p.resetJointState(uid, j, q, physicsClientId=client)
    for j in fingers:
        p.changeDynamics(uid, j, lateralFriction=1.5, physicsClientId=client)
    tcp = names["panda_grasptarget_hand"]
    return SceneIds(client, table, uid, -1, blocks, links, joints, "panda", fingers, arm, tcp)


def spot_clear(xy: np.ndarray, other: np.ndarray) -> bool:
    """Whether a block at ``xy`` keeps out of the push lane (+-0.075 m in y, 0.24 m in x) of a
    block at ``other``, so pushing either by CALVIN's 0.1 m never hits the other."""
    d = np.abs(np.asarray(xy)[:2] - np.asarray(other)[:2])
    return bool(d[1] >= 0.075 or d[0] >= 0.24)


def yaw_of(quat: Any) -> float:
    """Yaw (rad) of a quaternion (x, y, z, w)."""
    return float(p.getEulerFromQuaternion(quat)[2])
