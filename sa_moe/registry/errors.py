"""Errors of the plugin registry. Each names the thing, the value and the way out."""

from __future__ import annotations

import difflib
from collections.abc import Iterable

from sa_moe.errors import SaMoeError


class PluginError(SaMoeError):
    """Base class of every registry error."""


class DuplicatePluginError(PluginError, ValueError):
    """Two plugins registered the same name for the same kind."""

    def __init__(self, kind: str, name: str, first: str, second: str) -> None:
        self.kind, self.name, self.first, self.second = kind, name, first, second
        super().__init__(
            f"{kind} {name!r} is registered twice: first by {first}, then by {second}; "
            f"a name must be unique per kind: rename one of them or uninstall one of the packages"
        )


class UnknownPluginError(PluginError, LookupError):
    """A lookup of a name (or kind) that nothing registered."""

    def __init__(self, kind: str, name: str, available: Iterable[str], note: str = "") -> None:
        self.kind, self.name = kind, name
        self.available = sorted(available)
        close = difflib.get_close_matches(name, self.available, n=3, cutoff=0.6)
        hint = f"did you mean {' or '.join(repr(c) for c in close)}? " if close else ""
        listed = ", ".join(self.available) if self.available else "(none registered)"
        msg = f"unknown {kind} {name!r}; {hint}available: {listed}"
        if note:
            msg += f"; {note}"
        super().__init__(msg)


class PluginLoadError(PluginError, ImportError):
    """A registered lazy target, or a whole plugin, could not be imported."""


class InvalidRegistrationError(PluginError, ValueError):
    """A plugin called ``register`` with a bad name or target."""


def did_you_mean(word: str, options: Iterable[str]) -> str:
    """Return ``"did you mean 'x'? "`` for the closest options to ``word`` (or ``""``)."""
    close = difflib.get_close_matches(word, list(options), n=3, cutoff=0.6)
    return f"did you mean {' or '.join(repr(c) for c in close)}? " if close else ""
