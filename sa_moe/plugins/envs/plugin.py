"""Registers the first-party simulators with ``sa_moe.registry`` (lazy targets: mujoco and
pybullet are imported only when an env is built)."""

from __future__ import annotations

from sa_moe.registry import hookimpl


@hookimpl
def sa_moe_register_envs(register) -> None:
    """``tabletop`` (LIBERO-like, MuJoCo) and ``playtable`` (CALVIN-like, PyBullet)."""
    register(
        "tabletop",
        "sa_moe.plugins.envs.tabletop:TabletopEnv",
        description="LIBERO-like MuJoCo tabletop: spatial/object/goal/long suites, 7-D delta actions at 20 Hz",
    )
    register(
        "playtable",
        "sa_moe.plugins.envs.playtable:PlayTableEnv",
        description="CALVIN-like PyBullet play table: 34-task oracle, 5-instruction chains at 30 Hz",
    )
