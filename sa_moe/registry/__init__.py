"""Plugin registry: pluggy hooks, ``Registry[T]`` per kind, entry-point loading, Hydra bridge.

Plugin authors need only ``hookimpl`` (see ``sa_moe.registry.hookspecs`` for the hooks); the rest
of sa-moe uses ``lookup(kind, name)`` and ``available(kind)``.
"""

from sa_moe.registry.errors import (
    DuplicatePluginError,
    InvalidRegistrationError,
    PluginError,
    PluginLoadError,
    UnknownPluginError,
)
from sa_moe.registry.hookspecs import ENTRY_POINT_GROUP, KINDS, Register, hookimpl, hookspec
from sa_moe.registry.manager import (
    BUILTIN_PLUGINS,
    DISABLE_AUTOLOAD_ENV,
    PluginInfo,
    PluginManager,
    PluginProblem,
    available,
    get_plugin_manager,
    lookup,
    reset_plugin_manager,
)
from sa_moe.registry.registry import Entry, Registry

__all__ = [
    "BUILTIN_PLUGINS",
    "DISABLE_AUTOLOAD_ENV",
    "ENTRY_POINT_GROUP",
    "KINDS",
    "DuplicatePluginError",
    "Entry",
    "InvalidRegistrationError",
    "PluginError",
    "PluginInfo",
    "PluginLoadError",
    "PluginManager",
    "PluginProblem",
    "Register",
    "Registry",
    "UnknownPluginError",
    "available",
    "get_plugin_manager",
    "hookimpl",
    "hookspec",
    "lookup",
    "reset_plugin_manager",
]
