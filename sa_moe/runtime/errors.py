"""Errors of the duplex runtime."""

from __future__ import annotations

from sa_moe.errors import SaMoeError


class RuntimeSetupError(SaMoeError, ValueError):
    """A session cannot be set up from the given system (names the missing part and the fix)."""
