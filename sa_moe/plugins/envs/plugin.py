"""Registers the first-party simulators with ``sa_moe.registry`` (lazy targets: mujoco and
pybullet are imported only when an env is built)."""

from __future__ import annotations

from sa_moe.registry import hookimpl


@hookimpl
def sa_moe_register_envs(register) -> None:
    """``tabletop`` (LIBERO-like, MuJoCo), ``playtable`` (CALVIN-like, PyBullet) and the optional
    ``libero`` adapter (the real benchmark, when installed)."""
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
    register(
        "libero",
        "sa_moe.plugins.envs.libero_adapter:LiberoEnv",
        description="the real LIBERO (optional extra, OpenVLA evaluation protocol)",
    )
