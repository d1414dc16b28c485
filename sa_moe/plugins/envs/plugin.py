"""Registers the first-party simulators with ``sa_moe.registry`` (lazy targets: mujoco and
pybullet are imported only when an env is built)."""

from __future__ import annotations

from sa_moe.registry import hookimpl


@hookimpl
def sa_moe_register_envs(register) -> None:
    """``tabletop`` (LIBERO-like, MuJoCo), ``playtable`` (CALVIN-like, PyBullet) and the optional
    ``libero`` / ``calvin`` adapters (the real benchmarks, when installed)."""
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
    register(
        "calvin",
        "sa_moe.plugins.envs.calvin_adapter:CalvinEnv",
        description="the real CALVIN calvin_env (optional extra, CALVIN's oracle and chains)",
    )
