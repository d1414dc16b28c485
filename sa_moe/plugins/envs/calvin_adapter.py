"""``calvin``: the real CALVIN environment behind the play table's interface (an optional extra).

Needs ``calvin_env`` (the PyBullet play table, its URDFs and textures), CALVIN's task oracle config
(``new_playtable_tasks.yaml``), ``calvin_agent.evaluation.utils.get_env_state_for_initial_condition``
(from ``calvin_models``) and a CALVIN dataset split for the scene config (``calvin_debug_dataset``
or ``task_D_D/validation``: its ``.hydra/merged_config.yaml``; the full split is 1.3 GB). Install
in its own virtual environment (CALVIN pins old gym/hydra releases)::

    python -m venv .venv-calvin && . .venv-calvin/bin/activate
    pip install -e .  # sa-moe
    git clone --recurse-submodules <CALVIN repository> calvin
    pip install -e calvin/calvin_env/tacto -e calvin/calvin_env -e calvin/calvin_models
    (cd calvin/dataset && sh download_data.sh debug)  # or D for task_D_D
    export CALVIN_DATASET=$PWD/calvin/dataset/calvin_debug_dataset/validation

Then ``CalvinEnv(dataset_path=...)`` steps the real simulator and judges success with CALVIN's own
oracle, and ``evaluate_chains(..., env=CalvinEnv(...))`` runs CALVIN's protocol (the same chain
sampler, 360 steps per subtask, stop at the first failure). Tests of this adapter skip when
``calvin_env`` is missing.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sa_moe.plugins.envs.base import CalvinConventions, EnvError, validate_action
from sa_moe.plugins.envs.playtable.tasks import TASK_NAMES, TASKS

CAMERAS = ("rgb_static", "rgb_gripper")
EP_LEN = 360
#: the one line ``sa-moe eval env=calvin`` says when CALVIN is missing
INSTALL_LINE = (
    "env=calvin needs the real CALVIN, which is not installed here (import {what} failed: {err}); "
    "install the optional extra into the environment that runs sa-moe (its own virtual "
    "environment: CALVIN pins old gym/hydra): pip install -e calvin/calvin_env -e "
    "calvin/calvin_models from CALVIN's repository with a dataset split (see "
    "sa_moe/plugins/envs/calvin_adapter.py), or evaluate the built-in play table with env=playtable"
)
INSTALL_HINT = (
    "the real CALVIN is not installed (import {what} failed: {err}). It is an optional extra: "
    "install calvin_env and calvin_models with a dataset split in a separate virtual environment "
    "(see sa_moe/plugins/envs/calvin_adapter.py), or use make('playtable', ...) for the built-in "
    "CALVIN-like play table"
)


def calvin_available() -> bool:
    """True when ``calvin_env`` imports."""
    try:
        import calvin_env  # noqa: F401
    except Exception:  # noqa: BLE001 - any import failure means "not usable"
        return False
    return True


def calvin_missing(dataset_path: str | os.PathLike | None = None) -> str | None:
    """None when CALVIN can run (``calvin_env`` and ``calvin_agent`` import and the dataset
    split ``dataset_path``, else ``$CALVIN_DATASET``, is a directory); else the one line why."""
    for what in ("calvin_env", "calvin_agent"):
        try:
            __import__(what)
        except Exception as err:  # noqa: BLE001 - any import failure means "not usable"
            return INSTALL_LINE.format(what=what, err=f"{type(err).__name__}: {err}")
    path = dataset_path or os.environ.get("CALVIN_DATASET")
    if not path or not Path(path).is_dir():
        return (
            f"env=calvin: the CALVIN dataset split {path!r} is not a directory; pass "
            "paths.calvin_dataset=DIR (the split holding .hydra/merged_config.yaml, e.g. "
            "calvin_debug_dataset/validation) or set CALVIN_DATASET"
        )
    return None


def _default_tasks_config() -> Path:
    """CALVIN's oracle config shipped with ``calvin_models`` (``new_playtable_tasks.yaml``)."""
    import calvin_agent

    root = Path(calvin_agent.__file__).resolve().parent.parent
    return root / "conf" / "callbacks" / "rollout" / "tasks" / "new_playtable_tasks.yaml"


class CalvinEnv(CalvinConventions):
    """The real CALVIN play table with ``PlayTableEnv``'s API.

    ``reset(seed, options={"state": symbolic})`` places the scene in a CALVIN start state
    (``get_env_state_for_initial_condition``), ``set_task(name)`` starts a subtask (the oracle's
    start info), ``step(action [7])`` applies a relative action (gripper binarised to CALVIN's
    +-1), ``info["success"]`` is CALVIN's oracle. Observations: ``robot_obs`` [15], ``scene_obs``
    [24] and the requested ``rgb_*`` images, as the built-in play table's. ``image_size`` is
    accepted for the uniform ``make(name, image_size=...)`` of evaluation and ignored: CALVIN
    renders at its scene config's sizes (200 and 84 px), which the image modality resizes.
    """

    name = "calvin"
    action_dim = 7
    control_hz = 30.0

    def __init__(
        self,
        dataset_path: str | os.PathLike | None = None,
        tasks_config: str | os.PathLike | None = None,
        task: str | None = None,
        cameras: Sequence[str] = CAMERAS,
        max_steps: int = EP_LEN,
        show_gui: bool = False,
        image_size: int | None = None,
    ) -> None:
        try:
            import hydra
            from calvin_env.envs.play_table_env import get_env
            from omegaconf import OmegaConf
        except Exception as err:  # noqa: BLE001
            raise EnvError(INSTALL_HINT.format(what="calvin_env", err=err)) from err
        try:
            from calvin_agent.evaluation.utils import get_env_state_for_initial_condition
        except Exception as err:  # noqa: BLE001
            raise EnvError(INSTALL_HINT.format(what="calvin_agent", err=err)) from err
        dataset_path = dataset_path or os.environ.get("CALVIN_DATASET")
        if not dataset_path or not Path(dataset_path).is_dir():
            raise EnvError(
                f"calvin: dataset_path {dataset_path!r} is not a directory; pass the split holding "
                "'.hydra/merged_config.yaml' (e.g. calvin_debug_dataset/validation) or set CALVIN_DATASET"
            )
        if task is not None and task not in TASKS:
            raise EnvError(f"calvin: unknown task {task!r}; choose one of {', '.join(TASK_NAMES)}")
        bad = [c for c in cameras if c not in CAMERAS]
        if bad:
            raise EnvError(f"calvin: unknown camera(s) {bad}; choose from {CAMERAS} or ()")
        config = Path(tasks_config) if tasks_config else _default_tasks_config()
        if not config.is_file():
            raise EnvError(
                f"calvin: task oracle config {str(config)!r} not found; pass tasks_config="
            )
        self._env = get_env(Path(dataset_path), show_gui=show_gui)
        self._oracle = hydra.utils.instantiate(OmegaConf.load(config))
        self._initial = get_env_state_for_initial_condition
        self.cameras = tuple(cameras)
        self.max_steps = max_steps
        self.task = task
        self._start: dict | None = None
        self._steps = 0
        self._obs_raw: dict | None = None

    @property
    def instruction(self) -> str:
        """CALVIN's annotation for the current task."""
        if self.task is None:
            raise EnvError("calvin: no task set; pass task=... or call set_task(name)")
        return TASKS[self.task].instruction

    def _convert(self, raw: dict) -> dict[str, np.ndarray]:
        obs = {"robot_obs": np.asarray(raw["robot_obs"]), "scene_obs": np.asarray(raw["scene_obs"])}
        for cam in self.cameras:
            obs[cam] = np.asarray(raw["rgb_obs"][cam], dtype=np.uint8)
        return obs

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict, dict]:
        """Place the scene in ``options["state"]`` (a CALVIN symbolic start state)."""
        options = dict(options or {})
        if "task" in options:
            if options["task"] not in TASKS:
                raise EnvError(
                    f"calvin: unknown task {options['task']!r}; choose one of {', '.join(TASK_NAMES)}"
                )
            self.task = options["task"]
        if "state" not in options:
            raise EnvError(
                "calvin: reset needs options={'state': ...} (a CALVIN start state, e.g. from sample_chains)"
            )
        if seed is not None:
            self._env.seed(seed)
        robot_obs, scene_obs = self._initial(options["state"])
        self._obs_raw = self._env.reset(robot_obs=robot_obs, scene_obs=scene_obs)
        if self.task is not None:
            self.set_task(self.task)
        return self._convert(self._obs_raw), {"success": False, "task": self.task, "steps": 0}

    def set_task(self, task: str) -> None:
        """Begin ``task`` from the current state (CALVIN's start info for the oracle)."""
        if task not in TASKS:
            raise EnvError(f"calvin: unknown task {task!r}; choose one of {', '.join(TASK_NAMES)}")
        self.task, self._start, self._steps = task, self._env.get_info(), 0

    def observe(self) -> dict[str, np.ndarray]:
        """The current observation."""
        return self._convert(self._env.get_obs())

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        """One 30 Hz relative action [7] -> (obs, reward, terminated, truncated, info)."""
        if self._start is None:
            raise EnvError(
                "calvin: step() before reset()/set_task(); call env.reset(seed=..., options=...) first"
            )
        a = np.clip(validate_action(action, 7, env="calvin"), -1.0, 1.0)
        a[6] = 1.0 if a[6] >= 0 else -1.0  # CALVIN's robot reads the gripper as +-1
        raw, _, _, info = self._env.step(a)
        self._steps += 1
        success = bool(self._oracle.get_task_info_for_set(self._start, info, {self.task}))
        truncated = self._steps >= self.max_steps and not success
        out = {
            "success": success,
            "task": self.task,
            "instruction": self.instruction,
            "steps": self._steps,
        }
        return self._convert(raw), float(success), success, truncated, out

    def scripted_demonstrator(self) -> Callable[[Any], np.ndarray]:
        """Not available: the real CALVIN exposes no privileged expert."""
        raise EnvError(
            "calvin: the real CALVIN has no scripted expert; use its recorded play data, or "
            "make('playtable', ...).scripted_demonstrator() on the built-in play table"
        )

    def close(self) -> None:
        """Disconnect CALVIN's PyBullet client."""
        if getattr(self, "_env", None) is not None:
            self._env.close()
            self._env = None
