"""A stand-in for the real CALVIN (``calvin_env`` + ``calvin_agent``) with the calls the adapter
makes: ``get_env(dataset_path)``, ``get_env_state_for_initial_condition(state)`` and the task
oracle that ``hydra.utils.instantiate`` builds from ``new_playtable_tasks.yaml``.

The end effector (``robot_obs[:3]``) starts where the symbolic start state puts it and moves with
the action's first three numbers (0.01 m per unit); the oracle says a subtask succeeded once the
env has stepped ``SUCCESS_AFTER[0]`` times since the subtask started (None: never)."""

from __future__ import annotations

import sys
import types
from pathlib import Path
from typing import Any

import numpy as np

#: steps after ``set_task`` from which the oracle reports success (None: never)
SUCCESS_AFTER: list[int | None] = [None]
#: the symbolic start states the env was reset to, in order
STARTS: list[dict[str, Any]] = []


def _state_vectors(state: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    robot, scene = np.zeros(15), np.zeros(24)
    robot[:3] = [0.1 * int(state.get("led", 0)), 0.1 * int(state.get("lightbulb", 0)), 0.5]
    scene[0] = 1.0 if state.get("drawer") == "open" else 0.0
    STARTS.append(dict(state))
    return robot, scene


class FakePlayTable:
    """``calvin_env``'s play table: ``reset(robot_obs, scene_obs)``, ``step``, ``get_info``."""

    def __init__(self) -> None:
        self.robot, self.scene, self.steps = np.zeros(15), np.zeros(24), 0
        self.closed = False

    def seed(self, seed: int) -> None:
        pass

    def get_obs(self) -> dict[str, Any]:
        rgb = {"rgb_static": np.zeros((200, 200, 3), np.uint8),
               "rgb_gripper": np.zeros((84, 84, 3), np.uint8)}  # fmt: skip
        return {"robot_obs": self.robot.copy(), "scene_obs": self.scene.copy(), "rgb_obs": rgb}

    def get_info(self) -> dict[str, Any]:
        return {"steps": self.steps}

    def reset(self, robot_obs: np.ndarray, scene_obs: np.ndarray) -> dict[str, Any]:
        self.robot, self.scene = np.array(robot_obs, float), np.array(scene_obs, float)
        return self.get_obs()

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, dict[str, Any]]:
        self.robot[:3] += 0.01 * np.asarray(action, dtype=np.float64)[:3]
        self.steps += 1
        return self.get_obs(), 0.0, False, self.get_info()

    def close(self) -> None:
        self.closed = True


class FakeOracle:
    """CALVIN's ``Tasks`` oracle: the tasks of ``tasks`` achieved between two infos."""

    def get_task_info_for_set(self, start: dict, end: dict, tasks: set[str]) -> set[str]:
        n = SUCCESS_AFTER[0]
        return set(tasks) if n is not None and end["steps"] - start["steps"] >= n else set()


def install(monkeypatch: Any, root: Path) -> Path:
    """Put the fake ``calvin_env`` and ``calvin_agent`` into ``sys.modules`` for one test; write
    the oracle config below ``root``; return a dataset split directory for ``dataset_path``."""
    models = Path(root) / "calvin_models"
    config = models / "conf" / "callbacks" / "rollout" / "tasks" / "new_playtable_tasks.yaml"
    config.parent.mkdir(parents=True, exist_ok=True)
    config.write_text("_target_: tests.robustness.fake_calvin.FakeOracle\n")
    (models / "calvin_agent").mkdir(exist_ok=True)
    dataset = Path(root) / "calvin_debug_dataset" / "validation"
    dataset.mkdir(parents=True, exist_ok=True)
    mods: dict[str, types.ModuleType] = {}
    for name in ("calvin_env", "calvin_env.envs", "calvin_env.envs.play_table_env",
                 "calvin_agent", "calvin_agent.evaluation", "calvin_agent.evaluation.utils"):  # fmt: skip
        mods[name] = types.ModuleType(name)
    mods["calvin_env.envs.play_table_env"].get_env = lambda path, show_gui=False: FakePlayTable()
    utils = mods["calvin_agent.evaluation.utils"]
    utils.get_env_state_for_initial_condition = _state_vectors
    mods["calvin_agent"].__file__ = str(models / "calvin_agent" / "__init__.py")
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    SUCCESS_AFTER[0] = None
    STARTS.clear()
    return dataset
