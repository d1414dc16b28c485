"""CALVIN-like play table on PyBullet: ``PlayTableEnv``, CALVIN's 34 tasks and its chain
evaluation (``evaluate_chains``).

    env = PlayTableEnv(task="open_drawer")            # rgb_static 200 px, rgb_gripper 84 px
    obs, info = env.reset(seed=0)
    expert = env.scripted_demonstrator()
    obs, reward, terminated, truncated, info = env.step(expert(obs))   # info["success"]
    ep = env.record(seed=1, action_repeat=3)          # a 10 Hz demonstration (Episode)
    res = evaluate_chains(lambda e: e.scripted_demonstrator(), n_chains=100, seed=0, cameras=())
    res.avg_len, res.success_rates                    # 5.0, [1.0] * 5

Files: ``scene`` (the table, blocks and floating gripper, built in code), ``tasks`` (names,
instructions, oracle predicates, symbolic chains), ``experts`` (waypoint experts), ``env``,
``evaluation`` (CALVIN's protocol), ``defective`` (infeasible instructions).
"""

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
