"""The sa-moe error family: every error sa-moe raises on purpose is a ``SaMoeError``.

Messages name the thing, the value and the way out. The CLI prints a ``SaMoeError`` as one or two
lines and exits with status 1 (the traceback with ``--debug`` or ``HYDRA_FULL_ERROR=1``); any other
exception is a bug and is shown with its traceback. Each subsystem keeps its own subclass
(``BuildError``, ``LayoutError``, ``EnvError``, ...), which also derives from the builtin class it
has always been (``ValueError`` mostly), so ``except ValueError`` keeps working.
"""

from __future__ import annotations


class SaMoeError(Exception):
    """Base of every deliberate sa-moe error (names the thing, the value and the way out)."""


class StreamError(SaMoeError, ValueError):
    """A streaming input that does not match what the session declared (keys, shapes, rates)."""
