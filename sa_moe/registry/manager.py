"""The plugin manager: loads built-in and third-party plugins once and fills one registry per kind.

This is the typed wrapper over pluggy: nothing else in sa-moe touches pluggy. Built-in plugin
modules (``BUILTIN_PLUGINS``) are loaded first, as ordinary plugins through the same hooks a third
party uses; then every entry point of group ``sa_moe`` (unless autoloading is disabled by
``SA_MOE_DISABLE_PLUGIN_AUTOLOAD=1`` or ``autoload_entry_points=False``). A plugin that fails to
import, or whose hook raises, is recorded in ``manager.problems`` with its package and the
exception; the other plugins keep working.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pluggy

from sa_moe.registry import hookspecs
from sa_moe.registry.errors import (
    DuplicatePluginError,
    InvalidRegistrationError,
    PluginError,
    PluginLoadError,
    UnknownPluginError,
    did_you_mean,
)
from sa_moe.registry.registry import Entry, Registry

#: First-party plugin modules, loaded as default plugins. A missing or broken one is an error
#: (``PluginLoadError`` when the manager loads): built-ins are never skipped silently.
BUILTIN_PLUGINS: tuple[str, ...] = (
    "sa_moe.plugins.envs.plugin",
    "sa_moe.plugins.speech.plugin",
    "sa_moe.plugins.speech_out.plugin",
    "sa_moe.plugins.action.plugin",
    "sa_moe.plugins.vision.plugin",
    "sa_moe.plugins.text.plugin",
    "sa_moe.tasks.plugin",
    "sa_moe.architectures.plugin",
)
BUILTIN_PACKAGE = "sa-moe"
#: plural spellings (as in the hook names) accepted for each kind: "envs" -> "env"
KIND_ALIASES: dict[str, str] = {
    hook.removeprefix("sa_moe_register_"): kind for kind, hook in hookspecs.KIND_HOOKS.items()
}
DISABLE_AUTOLOAD_ENV = "SA_MOE_DISABLE_PLUGIN_AUTOLOAD"


def autoload_disabled_by_env() -> bool:
    """True when ``SA_MOE_DISABLE_PLUGIN_AUTOLOAD`` is set to 1/true/yes/on."""
    return os.environ.get(DISABLE_AUTOLOAD_ENV, "").strip().lower() in {"1", "true", "yes", "on"}


@dataclass(frozen=True)
class PluginInfo:
    """A loaded plugin: its pluggy name, distribution, and where it came from."""

    name: str
    package: str
    origin: str  # "built-in" or "entry point <name> = <value>"

    @property
    def source(self) -> str:
        """Human-readable source used in errors: ``package (name)``."""
        return self.name if self.package == self.name else f"{self.package} ({self.name})"


@dataclass(frozen=True)
class PluginProblem:
    """A plugin that failed (import, hook, conflict); reported, never fatal for the others."""

    plugin: str
    package: str
    stage: str  # "import", a hook name, or "conflict"
    error: str

    def __str__(self) -> str:
        return f"plugin {self.plugin!r} from package {self.package!r} failed at {self.stage}: {self.error}"


@dataclass
class SearchPathEntry:
    """One config directory contributed by a plugin through ``sa_moe_config_searchpath``."""

    provider: str  # plugin name, used by Hydra as the provider of the search-path entry
    path: str  # a Hydra search-path URL: "pkg://module.path" or "file:///abs/dir"
    package: str = field(default="")


def _spec_exists(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # parent package missing
        return False


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


class PluginManager:
    """Loads plugins (built-ins + entry points) and exposes one ``Registry`` per kind."""

    def __init__(
        self,
        *,
        builtins: Sequence[str] = BUILTIN_PLUGINS,
        autoload_entry_points: bool = True,
        entry_point_group: str = hookspecs.ENTRY_POINT_GROUP,
    ) -> None:
        self._pm = pluggy.PluginManager(hookspecs.PROJECT)
        self._pm.add_hookspecs(hookspecs)
        self.builtins = tuple(builtins)
        self.autoload_entry_points = autoload_entry_points
        self.entry_point_group = entry_point_group
        self._info: dict[str, PluginInfo] = {}
        self._load_problems: list[PluginProblem] = []
        self._hook_problems: list[PluginProblem] = []
        self._registries: dict[str, Registry[Any]] | None = None
        self._searchpath: list[SearchPathEntry] | None = None
        self._loaded = False

    # ---------------------------------------------------------------- loading
    def load(self) -> PluginManager:
        """Import built-ins and entry points (once; later calls do nothing)."""
        if self._loaded:
            return self
        self._loaded = True
        for module in self.builtins:
            if not _spec_exists(module):
                raise PluginLoadError(
                    f"built-in plugin module {module!r} does not exist; the sa-moe install is "
                    "incomplete (reinstall it: pip install -e .) or BUILTIN_PLUGINS names a "
                    "module that was moved"
                )
            try:
                obj = importlib.import_module(module)
            except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the rest
                self._load_problems.append(
                    PluginProblem(module, BUILTIN_PACKAGE, "import", _describe(exc))
                )
                continue
            self._add(obj, module, BUILTIN_PACKAGE, "built-in")
        if self.autoload_entry_points:
            for ep in importlib.metadata.entry_points(group=self.entry_point_group):
                package = ep.dist.name if ep.dist is not None else ep.value.split(":")[0]
                name = f"{package}:{ep.name}"
                try:
                    obj = ep.load()
                except Exception as exc:  # noqa: BLE001
                    self._load_problems.append(
                        PluginProblem(name, package, "import", _describe(exc))
                    )
                    continue
                if self._pm.is_registered(obj):
                    continue  # e.g. a built-in also declared as an entry point
                self._add(obj, name, package, f"entry point {ep.name} = {ep.value}")
        return self

    def _add(self, plugin: object, name: str, package: str, origin: str) -> None:
        unknown = [
            attr
            for attr in dir(plugin)
            if attr.startswith("sa_moe_")
            and self._pm.parse_hookimpl_opts(plugin, attr) is not None
            and not hasattr(self._pm.hook, attr)
        ]
        if unknown:
            hooks = [h for h in dir(hookspecs) if h.startswith("sa_moe_")]
            self._load_problems.append(
                PluginProblem(
                    name,
                    package,
                    "import",
                    "; ".join(f"unknown hook {u!r}, {did_you_mean(u, hooks)}" for u in unknown)
                    + f"known hooks: {', '.join(hooks)}",
                )
            )
            return
        try:
            self._pm.register(plugin, name=name)
        except Exception as exc:  # noqa: BLE001 - pluggy's PluginValidationError, bad signatures
            self._load_problems.append(PluginProblem(name, package, "import", _describe(exc)))
            return
        self._info[name] = PluginInfo(name, package, origin)
        self._invalidate()

    def register_plugin(self, plugin: object, name: str, *, package: str = "") -> None:
        """Add a plugin object by hand (tests, notebooks); registries are rebuilt."""
        self.load()
        if name in self._info:
            raise InvalidRegistrationError(
                f"a plugin named {name!r} is already registered ({self._info[name].source}); "
                f"pick another name or unregister it first"
            )
        before = len(self._load_problems)
        self._add(plugin, name, package or name, "registered at runtime")
        if len(self._load_problems) > before:
            raise PluginError(str(self._load_problems.pop()))

    def unregister_plugin(self, name: str) -> None:
        """Remove a plugin added by ``register_plugin`` (or any loaded plugin) by name."""
        if name not in self._info:
            raise UnknownPluginError("plugin", name, self._info)
        self._pm.unregister(name=name)
        del self._info[name]
        self._invalidate()

    def _invalidate(self) -> None:
        self._registries = None
        self._searchpath = None

    # ---------------------------------------------------------------- hooks
    def _impls(self, hook: str) -> list[tuple[PluginInfo, Callable[..., Any], list[str]]]:
        caller = getattr(self._pm.hook, hook)
        out = []
        for impl in caller.get_hookimpls():  # registration order: built-ins first
            if impl.hookwrapper or impl.wrapper:
                continue
            out.append((self._info[impl.plugin_name], impl.function, list(impl.argnames)))
        return out

    def _build_registries(self) -> dict[str, Registry[Any]]:
        self.load()
        self._hook_problems = []
        registries: dict[str, Registry[Any]] = {k: Registry(k) for k in hookspecs.KINDS}
        for kind, hook in hookspecs.KIND_HOOKS.items():
            reg = registries[kind]
            for info, function, argnames in self._impls(hook):
                pending: list[tuple[str, Any, dict[str, Any]]] = []

                def register(
                    name: str,
                    target: Any,
                    /,
                    _pending: list[tuple[str, Any, dict[str, Any]]] = pending,
                    _info: PluginInfo = info,
                    _kind: str = kind,
                    **meta: Any,
                ) -> None:
                    Registry(_kind).register(name, target, source=_info.source, **meta)  # validate
                    _pending.append((name, target, meta))

                try:
                    function(**{a: register for a in argnames})
                except Exception as exc:  # noqa: BLE001 - the other plugins keep working
                    self._hook_problems.append(
                        PluginProblem(info.name, info.package, hook, _describe(exc))
                    )
                    continue
                for name, target, meta in pending:
                    try:
                        reg.register(name, target, source=info.source, package=info.package, **meta)
                    except DuplicatePluginError as exc:
                        first = next(e for e in reg.entries() if e.name == name)
                        if first.package == BUILTIN_PACKAGE != info.package:
                            # a built-in always wins a clash; the third party gets the error
                            msg = (
                                f"{info.package} ({info.name}) registers {kind} {name!r}, which "
                                f"sa-moe provides built in; the built-in is kept: give yours "
                                "another name"
                            )
                            self._hook_problems.append(
                                PluginProblem(info.name, info.package, "conflict", msg)
                            )
                            continue
                        reg.mark_conflict(exc)
                        self._hook_problems.append(
                            PluginProblem(info.name, info.package, "conflict", str(exc))
                        )
        failed = [*self._load_problems, *self._hook_problems]
        notes = [str(p) for p in failed if p.stage != "conflict"]
        if notes:
            note = "plugins that failed to load (they may provide it): " + " | ".join(notes)
            for reg in registries.values():
                reg.notes.append(note)
        return registries

    # ---------------------------------------------------------------- queries
    @property
    def registries(self) -> dict[str, Registry[Any]]:
        """Every kind's Registry, built on first use and cached until plugins change."""
        if self._registries is None:
            self._registries = self._build_registries()
        return self._registries

    def registry(self, kind: str) -> Registry[Any]:
        """The registry of ``kind`` (one of ``hookspecs.KINDS``; the hooks' plurals also work)."""
        regs = self.registries
        kind = KIND_ALIASES.get(kind, kind)
        if kind not in regs:
            raise UnknownPluginError("plugin kind", kind, regs)
        return regs[kind]

    def lookup(self, kind: str, name: str) -> Any:
        """The object registered as ``name`` for ``kind`` (lazy targets are imported now)."""
        return self.registry(kind).get(name)

    def entry(self, kind: str, name: str) -> Entry[Any]:
        """The registration record (source, package, meta, target) of ``name``."""
        return self.registry(kind).entry(name)

    def available(self, kind: str) -> list[str]:
        """Sorted names registered for ``kind``."""
        return self.registry(kind).names()

    @property
    def plugins(self) -> list[PluginInfo]:
        """The loaded plugins, in load order."""
        self.load()
        return list(self._info.values())

    @property
    def problems(self) -> list[PluginProblem]:
        """Plugins that failed to import, whose hooks raised, or that registered a taken name."""
        if self._loaded and self._registries is None:
            self._registries = self._build_registries()
        return [*self._load_problems, *self._hook_problems]

    def config_searchpath(self) -> list[SearchPathEntry]:
        """The config directories returned by every plugin's ``sa_moe_config_searchpath``."""
        if self._searchpath is not None:
            return self._searchpath
        self.load()
        out: list[SearchPathEntry] = []
        hook = "sa_moe_config_searchpath"
        for info, function, _ in self._impls(hook):
            try:
                result = function()
                dirs: Iterable[Any] = (
                    [] if result is None else [result] if isinstance(result, str | Path) else result
                )
                for d in dirs:
                    out.append(SearchPathEntry(info.name, _to_search_url(d), info.package))
            except Exception as exc:  # noqa: BLE001
                self._load_problems.append(
                    PluginProblem(info.name, info.package, hook, _describe(exc))
                )
        self._searchpath = out
        return out


def _to_search_url(d: str | Path) -> str:
    """A Hydra search-path URL for a directory: ``pkg://`` and ``file://`` pass through."""
    s = str(d)
    if s.startswith(("pkg://", "file://")):
        return s
    path = Path(s).expanduser().resolve()
    if not path.is_dir():
        raise FileNotFoundError(
            f"config search path {s!r} is not a directory; return an existing directory or a "
            f"'pkg://module.path' URL from sa_moe_config_searchpath()"
        )
    return f"file://{path}"


_MANAGERS: dict[bool, PluginManager] = {}


def get_plugin_manager(*, autoload_entry_points: bool | None = None) -> PluginManager:
    """The process-wide plugin manager (created and loaded once, then cached).

    ``autoload_entry_points=None`` reads ``SA_MOE_DISABLE_PLUGIN_AUTOLOAD``.
    """
    if autoload_entry_points is None:
        autoload_entry_points = not autoload_disabled_by_env()
    manager = _MANAGERS.get(autoload_entry_points)
    if manager is None:
        manager = PluginManager(autoload_entry_points=autoload_entry_points).load()
        _MANAGERS[autoload_entry_points] = manager
    return manager


def reset_plugin_manager() -> None:
    """Forget the cached managers (tests that install plugins call this)."""
    _MANAGERS.clear()


def lookup(kind: str, name: str) -> Any:
    """The object registered as ``name`` for ``kind``, e.g. ``lookup("env", "tabletop")``."""
    return get_plugin_manager().lookup(kind, name)


def available(kind: str) -> list[str]:
    """Sorted names registered for ``kind``, e.g. ``available("expert")``."""
    return get_plugin_manager().available(kind)
