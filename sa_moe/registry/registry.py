"""``Registry[T]``: the names of one kind of plugin (envs, experts, ...) and their targets."""

from __future__ import annotations

import importlib
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from sa_moe.registry.errors import (
    DuplicatePluginError,
    InvalidRegistrationError,
    PluginLoadError,
    UnknownPluginError,
)

T = TypeVar("T")

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
_TARGET = re.compile(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*$")


def load_target(target: str) -> Any:
    """Import ``"package.module:attr.sub"`` and return the attribute.

    Raises ``ImportError``/``AttributeError`` from the import; callers wrap them.
    """
    module_name, _, attr_path = target.partition(":")
    obj: Any = importlib.import_module(module_name)
    for part in attr_path.split("."):
        obj = getattr(obj, part)
    return obj


@dataclass
class Entry(Generic[T]):
    """One registration: ``name`` -> ``target`` (an object or a lazy ``"module:attr"``)."""

    kind: str
    name: str
    target: T | str
    source: str  # who registered it, e.g. "sa-moe (sa_moe.plugins.envs.plugin)"
    package: str  # the distribution, e.g. "sa-moe" or "sa-moe-touch"
    meta: dict[str, Any] = field(default_factory=dict)
    _loaded: Any = field(default=None, repr=False)
    _is_loaded: bool = field(default=False, repr=False)

    @property
    def lazy(self) -> bool:
        """True if the target is a ``"module:attr"`` string not imported yet."""
        return isinstance(self.target, str) and not self._is_loaded

    @property
    def target_name(self) -> str:
        """The target as text (``"module:attr"`` for lazy or loaded objects)."""
        if isinstance(self.target, str):
            return self.target
        mod = getattr(self.target, "__module__", None)
        qual = getattr(self.target, "__qualname__", None)
        return f"{mod}:{qual}" if mod and qual else repr(self.target)

    def load(self) -> T:
        """Return the target, importing a lazy ``"module:attr"`` target once."""
        if not isinstance(self.target, str):
            return self.target
        if not self._is_loaded:
            try:
                self._loaded = load_target(self.target)
            except Exception as exc:  # noqa: BLE001 - any import-time failure is reported
                raise PluginLoadError(
                    f"{self.kind} {self.name!r} (registered by {self.source}) points at "
                    f"{self.target!r}, which failed to import: {type(exc).__name__}: {exc}; "
                    f"fix or reinstall package {self.package!r}"
                ) from exc
            self._is_loaded = True
        return self._loaded


class Registry(Generic[T]):
    """The names registered for one kind, with duplicate checks and helpful lookup errors.

    >>> r: Registry[type] = Registry("env")
    >>> r.register("tabletop", "sa_moe.plugins.envs.tabletop:TabletopEnv", source="me")
    >>> r.names()
    ['tabletop']
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, Entry[T]] = {}
        self._conflicts: dict[str, DuplicatePluginError] = {}
        self.notes: list[str] = []  # e.g. broken plugins that may have provided a missing name

    def register(
        self, name: str, target: T | str, *, source: str, package: str = "", **meta: Any
    ) -> Entry[T]:
        """Add ``name`` -> ``target``; a name registered twice raises ``DuplicatePluginError``."""
        if not isinstance(name, str) or not _NAME.match(name):
            raise InvalidRegistrationError(
                f"{source} registered the {self.kind} name {name!r}: names are non-empty strings "
                f"of letters, digits, '_', '.', '-' (they are written in Hydra configs)"
            )
        if isinstance(target, str) and not _TARGET.match(target):
            raise InvalidRegistrationError(
                f"{source} registered {self.kind} {name!r} with target {target!r}: a lazy target "
                f"is written 'package.module:attribute'; pass the object itself otherwise"
            )
        if target is None:
            raise InvalidRegistrationError(
                f"{source} registered {self.kind} {name!r} with target None; pass the object or "
                f"a 'package.module:attribute' string"
            )
        if name in self._entries:
            raise DuplicatePluginError(self.kind, name, self._entries[name].source, source)
        entry = Entry(self.kind, name, target, source, package or source, dict(meta))
        self._entries[name] = entry
        return entry

    def mark_conflict(self, error: DuplicatePluginError) -> None:
        """Make lookups of ``error.name`` raise ``error`` (used when loading many plugins)."""
        self._conflicts[error.name] = error

    def entry(self, name: str) -> Entry[T]:
        """The registration of ``name``; unknown names raise ``UnknownPluginError``."""
        if name in self._conflicts:
            raise self._conflicts[name]
        try:
            return self._entries[name]
        except KeyError:
            raise UnknownPluginError(
                self.kind, str(name), self._entries, "; ".join(self.notes)
            ) from None

    def get(self, name: str) -> T:
        """The (imported) target registered as ``name``."""
        return self.entry(name).load()

    def names(self) -> list[str]:
        """Sorted registered names."""
        return sorted(self._entries)

    def entries(self) -> list[Entry[T]]:
        """Registrations sorted by name."""
        return [self._entries[n] for n in self.names()]

    @property
    def conflicts(self) -> dict[str, DuplicatePluginError]:
        """Names registered by more than one plugin, with the error naming both."""
        return dict(self._conflicts)

    def __contains__(self, name: object) -> bool:
        return name in self._entries and name not in self._conflicts

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, names={self.names()})"
