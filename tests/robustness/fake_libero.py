"""A stand-in for the real LIBERO (``libero.libero``) with robosuite's rendering behaviour: a
frame is drawn into whichever GL context is current, as robosuite's ``MjRenderContext.render``
does (it never makes its own context current). Each fake context draws frames filled with its
own number, so a frame shows which context drew it.

Each suite has tasks with their own instruction and 50 initial states; the end effector starts at
a position given by the initial state and moves with the action's first three numbers (0.01 m
per unit), and LIBERO's ``done`` (its success predicate) turns true once the env has stepped
``SUCCESS_AFTER[0]`` times since its initial state was set (None: never)."""

from __future__ import annotations

import sys
import types
from typing import Any

import numpy as np

#: the GL context current in this process (None: none)
CURRENT: list[Any] = [None]
#: steps after ``set_init_state`` from which ``done`` is true (None: never succeeds)
SUCCESS_AFTER: list[int | None] = [None]
#: (bddl file, initial state) of every ``set_init_state``, in order
LOADED: list[tuple[str, Any]] = []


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
        self.bddl = bddl_file_name
        ctx = types.SimpleNamespace(gl_ctx=FakeGLContext())
        self.sim = types.SimpleNamespace(_render_context_offscreen=ctx)
        self.closed = False
        self.eef = np.zeros(3)
        self.stepped = 0

    def seed(self, seed: int) -> None:
        pass

    def _render(self) -> dict[str, np.ndarray]:
        n = CURRENT[0].number if CURRENT[0] is not None else 0
        frame = np.full((self.size, self.size, 3), n, np.uint8)
        return {"agentview_image": frame, "robot0_eye_in_hand_image": frame.copy(),
                "robot0_eef_pos": self.eef.copy()}  # fmt: skip

    def reset(self) -> dict[str, np.ndarray]:
        self.eef, self.stepped = np.zeros(3), 0
        return self._render()

    def set_init_state(self, state: Any) -> dict[str, np.ndarray]:
        LOADED.append((self.bddl, state))
        self.eef, self.stepped = np.array([0.01 * float(state), 0.0, 1.0]), 0
        return self._render()

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, dict]:
        self.eef = self.eef + 0.01 * np.asarray(action, dtype=np.float64)[:3]
        self.stepped += 1
        done = SUCCESS_AFTER[0] is not None and self.stepped >= SUCCESS_AFTER[0]
        return self._render(), float(done), done, {}

    def close(self) -> None:
        self.closed = True
        CURRENT[0] = None  # freeing a context leaves none current


class _Task:
    def __init__(self, suite: str, i: int) -> None:
        self.language = f"put the bowl {i} of {suite} on the plate"
        self.name = f"{suite}_task_{i}"
        self.problem_folder = suite
        self.bddl_file = f"{self.name}.bddl"


def _suite(name: str, n_tasks: int = 10) -> type:
    class _Suite:
        def __init__(self) -> None:
            self.n_tasks = n_tasks

        def get_task(self, i: int) -> _Task:
            return _Task(name, i)

        def get_task_init_states(self, i: int) -> list[int]:
            return list(range(50))

    return _Suite


def install(monkeypatch: Any) -> None:
    """Put the fake ``libero.libero`` into ``sys.modules`` for one test."""
    root = types.ModuleType("libero")
    lib = types.ModuleType("libero.libero")
    envs = types.ModuleType("libero.libero.envs")
    names = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
    suites = {n: _suite(n) for n in names} | {"libero_90": _suite("libero_90", 90)}
    lib.benchmark = types.SimpleNamespace(get_benchmark_dict=lambda: suites)
    lib.get_libero_path = lambda what: "/fake"
    envs.OffScreenRenderEnv = FakeOffScreenRenderEnv
    lib.envs = envs
    root.libero = lib
    for name, mod in (("libero", root), ("libero.libero", lib), ("libero.libero.envs", envs)):
        monkeypatch.setitem(sys.modules, name, mod)
    CURRENT[0] = None
    SUCCESS_AFTER[0] = None
    LOADED.clear()
