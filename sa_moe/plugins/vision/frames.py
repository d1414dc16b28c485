"""Rendered simulator frames for training and testing image tokenizers.

Two sources, both rendered headless with MuJoCo (EGL): ``tabletop_env_frames`` records scripted
episodes of the project's LIBERO-like ``TabletopEnv`` (front and wrist cameras), and
``render_tabletop_frames`` draws independent random scenes of a small procedural tabletop (table,
wall, primitive objects in random colours and places, a two-finger mocap gripper, a jittered front
camera) for when the scene itself should vary frame to frame.
"""

from __future__ import annotations

import numpy as np

from sa_moe.plugins.envs.base import ensure_headless_gl

_PALETTE = np.array(
    [
        [0.85, 0.15, 0.12],  # red
        [0.15, 0.55, 0.20],  # green
        [0.15, 0.30, 0.80],  # blue
        [0.95, 0.80, 0.15],  # yellow
        [0.10, 0.10, 0.10],  # black
        [0.95, 0.95, 0.92],  # white
        [0.90, 0.45, 0.65],  # pink
        [0.95, 0.55, 0.10],  # orange
    ]
)
_TABLE = np.array([[0.55, 0.40, 0.25], [0.65, 0.52, 0.36], [0.45, 0.33, 0.22], [0.75, 0.72, 0.68]])

_OBJECTS = (
    ("box", "0.03 0.03 0.03"),
    ("box", "0.05 0.025 0.02"),
    ("sphere", "0.03"),
    ("cylinder", "0.025 0.04"),
    ("cylinder", "0.06 0.012"),  # plate / bowl-like disc
)


def _scene_xml() -> str:
    bodies = []
    for i, (kind, size) in enumerate(_OBJECTS):
        bodies.append(
            f'<body name="obj{i}" pos="0 0 0.45"><freejoint/>'
            f'<geom name="obj{i}" type="{kind}" size="{size}" rgba="1 0 0 1"/></body>'
        )
    return f"""
<mujoco model="vq_tabletop">
  <visual><quality shadowsize="0" offsamples="0"/><global offwidth="256" offheight="256"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/></visual>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.3 0.3 0.32" rgb2="0.22 0.22 0.24"
      width="64" height="64"/>
    <material name="floor" texture="floor" texrepeat="6 6"/>
  </asset>
  <worldbody>
    <light pos="0.3 -0.4 1.6" dir="-0.2 0.3 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" size="2 2 0.1" material="floor"/>
    <geom name="wall" type="box" pos="0 0.6 0.8" size="1.2 0.02 0.8" rgba="0.78 0.80 0.82 1"/>
    <geom name="table" type="box" pos="0 0 0.2" size="0.4 0.35 0.2" rgba="0.55 0.4 0.25 1"/>
    {"".join(bodies)}
    <body name="gripper" mocap="true" pos="0 0 0.7">
      <geom name="palm" type="box" size="0.05 0.015 0.015" rgba="0.4 0.4 0.45 1" contype="0"
        conaffinity="0"/>
      <geom name="arm" type="cylinder" pos="0 0 0.15" size="0.015 0.14" rgba="0.6 0.6 0.62 1"
        contype="0" conaffinity="0"/>
      <geom name="finger_l" type="box" pos="-0.04 0 -0.04" size="0.008 0.012 0.03"
        rgba="0.3 0.3 0.33 1" contype="0" conaffinity="0"/>
      <geom name="finger_r" type="box" pos="0.04 0 -0.04" size="0.008 0.012 0.03"
        rgba="0.3 0.3 0.33 1" contype="0" conaffinity="0"/>
    </body>
    <camera name="front" pos="0 -0.62 0.82" xyaxes="1 0 0 0 0.55 0.835" fovy="55"/>
  </worldbody>
</mujoco>"""


def render_tabletop_frames(n: int, size: int = 64, *, seed: int = 0) -> np.ndarray:
    """Render n random tabletop scenes from the front camera: uint8 [n, size, size, 3]."""
    if n < 1 or not 8 <= size <= 256:
        raise ValueError(
            f"render_tabletop_frames: need n >= 1 and 8 <= size <= 256, got n={n}, size={size}"
        )
    ensure_headless_gl()
    import mujoco

    model = mujoco.MjModel.from_xml_string(_scene_xml())
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    table = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table")
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "front")
    cam_pos0 = model.cam_pos[cam].copy()
    geoms = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"obj{i}") for i in range(5)]
    half_h = [model.geom_size[g][0] if model.geom_type[g] == 2 else model.geom_size[g][-1]
              for g in geoms]  # fmt: skip
    frames = np.empty((n, size, size, 3), dtype=np.uint8)
    renderer = mujoco.Renderer(model, size, size)
    try:
        for k in range(n):
            model.geom_rgba[table, :3] = _TABLE[rng.integers(len(_TABLE))]
            model.cam_pos[cam] = cam_pos0 + rng.uniform(-0.03, 0.03, 3)
            shown = rng.random(len(geoms)) < 0.75
            for j, g in enumerate(geoms):
                model.geom_rgba[g, :3] = _PALETTE[rng.integers(len(_PALETTE))]
                adr = model.jnt_qposadr[model.body_jntadr[model.geom_bodyid[g]]]
                xy = rng.uniform([-0.3, -0.25], [0.3, 0.25])
                z = 0.4 + half_h[j] if shown[j] else -1.0  # hidden under the floor
                yaw = rng.uniform(0, np.pi)
                data.qpos[adr : adr + 7] = [*xy, z, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            data.mocap_pos[0] = rng.uniform([-0.3, -0.25, 0.5], [0.3, 0.25, 0.8])
            yaw = rng.uniform(-np.pi / 2, np.pi / 2)
            data.mocap_quat[0] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera="front")
            frames[k] = renderer.render()
    finally:
        renderer.close()
    return frames


def tabletop_env_frames(
    n: int,
    size: int = 64,
    *,
    seed: int = 0,
    cameras: tuple[str, ...] = ("agentview", "robot0_eye_in_hand"),
    action_repeat: int = 2,
) -> np.ndarray:
    """Frames of scripted episodes in ``TabletopEnv`` (the LIBERO-like simulator).

    Cycles over every suite and task, initial state ``seed + k`` for the k-th visit, and keeps
    every recorded observation of the chosen cameras until n frames: uint8 [n, size, size, 3].
    """
    from sa_moe.plugins.envs.tabletop import SUITES, TabletopEnv
    from sa_moe.plugins.envs.tabletop.suites import tasks_in_definition_order

    combos = [(s, t) for s in SUITES for t in tasks_in_definition_order(s)]
    out: list[np.ndarray] = []
    visit = 0
    while sum(len(f) for f in out) < n:
        suite, task = combos[visit % len(combos)]
        env = TabletopEnv(suite, task, image_size=size, cameras=cameras)
        try:
            ep = env.record(seed=(seed + visit // len(combos)) % env.num_init_states,
                            action_repeat=action_repeat)  # fmt: skip
        finally:
            env.close()
        out.extend(ep.frames[c] for c in cameras)
        visit += 1
    return np.concatenate(out)[:n]
