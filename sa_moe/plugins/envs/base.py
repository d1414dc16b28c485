"""What every simulator plugin shares: the episode record, action validation, defective
instructions, and the headless-GL setup. Both first-party simulators build on this; a third-party
env only needs the gymnasium-style API (``reset``/``step``/``close``, ``instruction``,
``scripted_expert()``)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class EnvError(ValueError):
    """Bad input to a simulator (action shape, NaN, unknown task...)."""


def validate_action(action: Any, dim: int, *, env: str) -> np.ndarray:
    """Return ``action`` as a float64 array [dim], or raise EnvError naming what is wrong."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (dim,):
        raise EnvError(
            f"{env}: action must have shape ({dim},) (dx, dy, dz, droll, dpitch, dyaw, gripper), "
            f"got {a.shape}; pass one action per step"
        )
    if not np.all(np.isfinite(a)):
        raise EnvError(
            f"{env}: action contains NaN or inf: {a.tolist()}; check the policy/decoder output"
        )
    return a


@dataclass
class DefectiveInstruction:
    """An infeasible instruction for the rejection task.

    kind is one of "visual" (a colour/shape not in the scene), "semantic" (an object not in the
    scene), "motion" (physically impossible), "out_of_context" (nonsense for a robot).
    """

    text: str
    kind: str
    reason: str


@dataclass
class Episode:
    """One recorded episode (scripted demonstration or policy rollout).

    frames: camera name -> uint8 array [T, H, W, 3] (T = number of steps recorded, obs before
    each action); actions [T, 7]; states: list of per-step privileged state dicts; facts: per-step
    progress facts for context-grounded questions, e.g. {"black_bowl": "in the gripper",
    "holding": "the black bowl"}.
    """

    env: str
    task: str
    instruction: str
    seed: int
    frames: dict[str, np.ndarray]
    actions: np.ndarray
    states: list[dict[str, Any]]
    facts: list[dict[str, str]]
    success: bool
    steps: int
    control_hz: float
    info: dict[str, Any] = field(default_factory=dict)


def ensure_headless_gl() -> str:
    """Pick a headless OpenGL backend for MuJoCo before it is imported: keep MUJOCO_GL if set,
    else EGL. Returns the backend name."""
    backend = os.environ.setdefault("MUJOCO_GL", "egl")
    if backend == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    elif backend == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    return backend
