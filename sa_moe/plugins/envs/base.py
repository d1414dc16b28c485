"""What every simulator plugin shares: the episode record, action validation, defective
instructions, the headless-GL setup, and ``Env``: the protocol the runtime uses (no ``getattr``
probes). A third-party env implements ``Env``."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sa_moe.errors import SaMoeError


class EnvError(SaMoeError, ValueError):
    """Bad input to a simulator (action shape, NaN, unknown task...)."""


@runtime_checkable
class Env(Protocol):
    """What the duplex loop and the modalities read from a simulator or robot.

    name: the env's registered name; control_hz: ``step`` calls per second; action_dim: length
    of one action; task_name: ``"suite/task"``; instruction: the task's spoken instruction;
    camera_keys: camera role (``"front"``, ``"wrist"``) -> observation key of its frame;
    observation_rates: observation key -> readings per second, for observations that are a
    series of readings per step (``robot0_gripper_force_torque``: [substeps, 6]).
    """

    name: str
    control_hz: float
    action_dim: int

    @property
    def task_name(self) -> str: ...

    @property
    def instruction(self) -> str: ...

    @property
    def camera_keys(self) -> Mapping[str, str]: ...

    @property
    def observation_rates(self) -> Mapping[str, float]: ...

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]: ...

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]: ...

    def close(self) -> None: ...


class CalvinConventions:
    """``Env`` members shared by the CALVIN-like play table and the real CALVIN adapter: the
    task name (``self.task``), the rendered ``self.cameras`` under CALVIN's keys, no series."""

    task: str | None
    cameras: tuple[str, ...]

    @property
    def task_name(self) -> str:
        """The current task's name (``""`` before one is chosen)."""
        return "" if self.task is None else str(self.task)

    @property
    def camera_keys(self) -> dict[str, str]:
        """Camera role -> observation key, for the rendered cameras (CALVIN's keys)."""
        roles = {"rgb_static": "front", "rgb_gripper": "wrist"}
        return {roles[c]: c for c in self.cameras}

    @property
    def observation_rates(self) -> dict[str, float]:
        """No series observations."""
        return {}


def check_env(env: Any) -> Env:
    """``env`` if it implements ``Env``, else EnvError naming the missing members."""
    members = ("name", "control_hz", "action_dim", "task_name", "instruction", "camera_keys",
               "observation_rates", "reset", "step", "close")  # fmt: skip
    missing = [m for m in members if not hasattr(env, m)]
    if missing:
        raise EnvError(
            f"env {type(env).__name__} lacks {missing} of the Env protocol "
            "(sa_moe.plugins.envs.base.Env); add them to run it in a duplex session"
        )
    return env


def validate_action(action: Any, dim: int, *, env: str) -> np.ndarray:
    """Return ``action`` as a float64 array [dim], or raise EnvError naming what is wrong."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise EnvError(
            f"{env}: action {action!r} is not {dim} numbers ({err}); pass a float array of "
            f"shape ({dim},) per step"
        ) from None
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
