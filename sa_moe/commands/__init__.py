"""The commands behind ``sa-moe``: each reads its config node and drives the library."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any


def override_key(override: str) -> str:
    """The key of a command-line override: ``+train.tasks={...}`` -> ``train.tasks``."""
    return override.split("=", 1)[0].lstrip("+~")


def out_dir(cfg: Any, kind: str, name: str | None, error: type[Exception]) -> Path:
    """``out`` (or ``run.out_dir``; default ``runs/<kind>/<name>-<time>``), checked to be a
    writable directory (or creatable under one) before anything expensive runs; a problem is
    ``error`` naming the path and the way out. Nothing is created here."""
    run = cfg.get("run") or {}
    given = cfg.get("out") or run.get("out_dir")
    out = (
        Path(str(given)) if given else Path(f"runs/{kind}/{name}-{time.strftime('%Y%m%d-%H%M%S')}")
    )
    probe = out
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise error(
            f"out={str(out)!r}: {str(probe)!r} is a file, not a directory; choose another out="
        )
    if not os.access(probe, os.W_OK):
        raise error(f"out={str(out)!r}: {str(probe)!r} is not writable; choose another out=")
    return out
