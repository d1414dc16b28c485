"""CALVIN-like play table on PyBullet: ``PlayTableEnv``, CALVIN's 34 tasks and its chain
evaluation (``evaluate_chains``)."""

from .env import CAMERAS, EP_LEN, PlayTableEnv
from .evaluation import ChainResult, evaluate_chains
from .tasks import TASK_NAMES, TASKS, sample_chains

__all__ = [
    "CAMERAS",
    "ChainResult",
    "EP_LEN",
    "PlayTableEnv",
    "evaluate_chains",
    "TASKS",
    "TASK_NAMES",
    "sample_chains",
]
