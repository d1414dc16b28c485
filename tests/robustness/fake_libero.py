"""A stand-in for the real LIBERO (``libero.libero``) with robosuite's rendering behaviour: a
frame is drawn into whichever GL context is current, as robosuite's ``MjRenderContext.render``
does (it never makes its own context current). Each fake context draws frames filled with its
own number, so a frame shows which context drew it."""

from __future__ import annotations

import sys
import types
from typing import Any

import numpy as np

#: the GL context current in this process (None: none)
CURRENT: list[Any] = [None]


class FakeGLContext:
    made = 0

    def __init__(self) -> None:
        FakeGLContext.made += 1
        self.number = FakeGLContext.made
        self.make_current()  # robosuite makes a new context current when it creates it

    def make_current(self) -> None:
        CURRENT[0] = self


class FakeOffScreenRenderEnv:
    """``OffScreenRenderEnv``: ``reset``/``set_init_state``/``step`` render both cameras."""

    def __init__(self, bddl_file_name: str, camera_heights: int, camera_widths: int) -> None:
        self.size = camera_heights
        ctx = types.SimpleNamespace(gl_ctx=FakeGLContext())
        self.sim = types.SimpleNamespace(_render_context_offscreen=ctx)
        self.closed = False

    def seed(self, seed: int) -> None:
        pass

    def _render(self) -> dict[str, np.ndarray]:
        n = CURRENT[0].number if CURRENT[0] is not None else 0
        frame = np.full((self.size, self.size, 3), n, np.uint8)
        return {"agentview_image": frame, "robot0_eye_in_hand_image": frame.copy(),
                "robot0_eef_pos": np.zeros(3)}  # fmt: skip

    def reset(self) -> dict[str, np.ndarray]:
        return self._render()

    def set_init_state(self, state: Any) -> dict[str, np.ndarray]:
        return self._render()

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, dict]:
        return self._render(), 0.0, False, {}

    def close(self) -> None:
        self.closed = True
        CURRENT[0] = None  # freeing a context leaves none current


class _Task:
    language = "put the bowl on the plate"
    name = "fake_task"
    problem_folder = "fake"
    bddl_file = "fake.bddl"


class _Suite:
    n_tasks = 10

    def get_task(self, i: int) -> _Task:
        return _Task()

    def get_task_init_states(self, i: int) -> list[int]:
        return list(range(50))


def install(monkeypatch: Any) -> None:
    """Put the fake ``libero.libero`` into ``sys.modules`` for one test."""
    root = types.ModuleType("libero")
    lib = types.ModuleType("libero.libero")
    envs = types.ModuleType("libero.libero.envs")
    lib.benchmark = types.SimpleNamespace(
        get_benchmark_dict=lambda: {"libero_spatial": _Suite, "libero_goal": _Suite}
    )
    lib.get_libero_path = lambda what: "/fake"
    envs.OffScreenRenderEnv = FakeOffScreenRenderEnv
    lib.envs = envs
    root.libero = lib
    for name, mod in (("libero", root), ("libero.libero", lib), ("libero.libero.envs", envs)):
        monkeypatch.setitem(sys.modules, name, mod)
    CURRENT[0] = None
