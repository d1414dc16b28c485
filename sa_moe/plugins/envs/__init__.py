"""Simulators: a LIBERO-like MuJoCo tabletop and a CALVIN-like PyBullet play table.

``make(name, **kwargs)`` resolves the env plugin by registered name (through ``sa_moe.registry``)
and builds it, so third-party envs are made the same way.
"""

from __future__ import annotations

from typing import Any


def make(name: str, **kwargs: Any) -> Any:
    """Build the env plugin registered as ``name`` (e.g. ``"tabletop"``, ``"playtable"``)."""
    from sa_moe.registry import lookup

    return lookup("envs", name)(**kwargs)


__all__ = ["make"]
