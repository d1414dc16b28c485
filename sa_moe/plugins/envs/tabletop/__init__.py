"""``tabletop``: a LIBERO-like MuJoCo tabletop (four suites, scripted experts, defective
instructions) that depends only on ``mujoco``.

``TabletopEnv(suite="spatial", task=0, image_size=128)``; see :mod:`.env` for the conventions.
"""

from sa_moe.plugins.envs.tabletop.env import CAMERAS, TabletopEnv
from sa_moe.plugins.envs.tabletop.language import Goal, GoalSyntaxError, Predicate, parse_goal
from sa_moe.plugins.envs.tabletop.suites import MAX_STEPS, NUM_INIT_STATES, SUITES, TASKS, get_task

__all__ = [
    "CAMERAS",
    "MAX_STEPS",
    "NUM_INIT_STATES",
    "SUITES",
    "TASKS",
    "Goal",
    "GoalSyntaxError",
    "Predicate",
    "TabletopEnv",
    "get_task",
    "parse_goal",
]
