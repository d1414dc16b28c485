"""Hydra bridge: a ``SearchPathPlugin`` that appends the config directories plugins return.

Hydra 1.3 discovers ``SearchPathPlugin`` classes by scanning the ``hydra_plugins`` namespace
package; ``hydra_plugins/sa_moe_searchpath`` re-exports the class below for that scan. The
``sa-moe`` CLI and ``sa_moe.conf.compose`` also register it explicitly
(``register_searchpath_plugin()``), so it works even where the namespace package is not installed.
"""

from __future__ import annotations

from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.plugins import Plugins
from hydra.plugins.search_path_plugin import SearchPathPlugin

from sa_moe.registry.manager import get_plugin_manager

SA_MOE_CONF = "pkg://sa_moe.conf"


class SaMoeSearchPathPlugin(SearchPathPlugin):
    """Append ``pkg://sa_moe.conf`` (if absent) and every plugin's ``sa_moe_config_searchpath()``."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        """Called by Hydra once per config loader; appends each directory at most once."""
        present = {element.path for element in search_path.get_path()}
        if SA_MOE_CONF not in present:
            # lets a user's own @hydra.main app use sa-moe's config groups
            search_path.append(provider="sa-moe", path=SA_MOE_CONF)
            present.add(SA_MOE_CONF)
        for entry in get_plugin_manager().config_searchpath():
            if entry.path not in present:
                search_path.append(provider=entry.provider, path=entry.path)
                present.add(entry.path)


def register_searchpath_plugin() -> None:
    """Make Hydra use ``SaMoeSearchPathPlugin`` (idempotent; registering twice is a no-op)."""
    Plugins.instance().register(SaMoeSearchPathPlugin)
