"""How many intra-op threads a streaming session uses.

A block of the tiny and small models is dozens of small kernels (one decode step is a
[B, 1] forward): intra-op parallelism gains little and a second thread stalls whenever another
process (the simulator, the cameras, anything on a robot's computer) holds a core. Measured with
``benchmarks/duplex_session.py`` on 2 cores (30 blocks, tiny ellsa): real-time factor p90 at 1 /
2 threads was 0.098 / 0.141 on a quiet machine and 0.116 / 0.539 beside one busy process
(December 2026; the README's benchmark table has the latest numbers). So ``auto`` takes 1 thread on hosts with up to
4 cores and half the cores (at most 8) above that.
"""

from __future__ import annotations

import os

import torch

from sa_moe.errors import SaMoeError


class ThreadsError(SaMoeError, ValueError):
    """A thread count that is neither ``auto`` nor a positive int."""


def streaming_threads(requested: int | str = "auto", cores: int | None = None) -> int:
    """The thread count for ``requested`` (``"auto"`` or an int >= 1) on a host of ``cores``."""
    if requested == "auto":
        n = cores if cores is not None else (os.cpu_count() or 1)
        return 1 if n <= 4 else min(8, n // 2)
    try:
        value = int(requested)
    except (TypeError, ValueError):
        value = 0
    if value < 1 or str(requested).strip() != str(value):
        raise ThreadsError(
            f"threads={requested!r}: give 'auto' or a positive number of threads (e.g. threads=1)"
        )
    return value


def use_streaming_threads(requested: int | str = "auto") -> int:
    """Set torch's intra-op thread count for streaming; returns it."""
    n = streaming_threads(requested)
    torch.set_num_threads(n)
    return n
