"""sa-moe's Hydra configs (shipped in the wheel) and ``compose``, the way to load them in code."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from omegaconf import DictConfig

CONF_DIR = Path(__file__).resolve().parent
CONFIG_MODULE = "sa_moe.conf"
CONFIG_NAME = "config"


def compose(overrides: Sequence[str] = (), *, config_name: str = CONFIG_NAME) -> DictConfig:
    """Compose sa-moe's config with command-line style overrides.

    E.g. ``compose(["experiment=ellsa_sva", "size=tiny"])``. Plugin config directories (``sa_moe_config_searchpath``) are on the search path.
    """
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from sa_moe.registry.hydra_searchpath import register_searchpath_plugin

    register_searchpath_plugin()
    if GlobalHydra.instance().is_initialized():
        GlobalHydra.instance().clear()
    with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
        return hydra_compose(config_name=config_name, overrides=list(overrides))


def experiment_names() -> list[str]:
    """Names of the experiments shipped with sa-moe (``conf/experiment/*.yaml``)."""
    return sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml"))
