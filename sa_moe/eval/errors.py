"""The evaluation's error (names the setting or file, the value and the way out)."""

from __future__ import annotations

from sa_moe.errors import SaMoeError


class EvalError(SaMoeError, ValueError):
    """An evaluation that cannot run or be read as asked."""
