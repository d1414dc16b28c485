"""Soak: a long duplex session (600 blocks = 10 minutes of stream) on the tiny `ellsa`.

Feeds noise-like speech in bursts and random 64 px frames block after block (no simulator, so only
the session is measured) and reports, for the incremental backend, the median block time around
block 60 and around the last block, their ratio (target <= 1.2: flat), the cache rows and the
process's resident memory growth; then, for the re-prefill backend over fewer blocks, how its
block time grows with its context (a least-squares line of ms against context rows, its R^2:
linear means near 1) and its memory at block 60 and at the last block: resident (with the
allocator's high-water mark) and live (after ``malloc_trim``), per context row.

    python benchmarks/soak.py [--blocks 600] [--reprefill-blocks 120] [--threads auto]
                              [--context-blocks 120]

``--context-blocks`` is ``run.context_blocks`` (the default of ``sa-moe run``/``eval``: 2 minutes of
every segment kept); ``--context-blocks 0`` keeps the layout's history (speech and text forever,
as released), whose block time grows with the cache.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import numpy as np
import torch

from sa_moe.builders import ellsa
from sa_moe.runtime import BlockInput, DuplexSession
from sa_moe.runtime.backends import release_free_heap
from sa_moe.runtime.threads import use_streaming_threads


def rss_mb() -> float:
    """Current resident memory of this process [MB] (Linux /proc)."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def blocks(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    keys = ("agentview_image", "robot0_eye_in_hand_image")
    for k in range(n):
        amp = 0.1 if (k // 5) % 3 == 0 else 0.0  # speech in 5 of every 15 blocks
        audio = (rng.standard_normal(16000) * amp).astype(np.float32)
        yield BlockInput(
            audio, {c: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for c in keys}
        )


def live_mb() -> float:
    """Resident memory after glibc hands its free heap back (``malloc_trim``): what the process
    still holds, without the allocator's high-water mark."""
    release_free_heap()
    return rss_mb()


def run(
    session: DuplexSession, n: int, marks: tuple[int, ...] = ()
) -> tuple[list[float], list[int], float, dict[int, tuple[float, float]]]:
    """Per-block ms, cache rows, RSS growth; at each block in ``marks``: (RSS, live) growth."""
    times, rows, at = [], [], {}
    session.reset(1)
    start = live_mb()
    for k, inp in enumerate(blocks(n), 1):
        t0 = time.perf_counter()
        session.step(inp)
        times.append((time.perf_counter() - t0) * 1e3)
        rows.append(len(session.cache))
        if k in marks:
            at[k] = (rss_mb() - start, live_mb() - start)
    return times, rows, rss_mb() - start, at


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--blocks", type=int, default=600)
    ap.add_argument("--reprefill-blocks", type=int, default=120)
    ap.add_argument("--threads", default="auto")
    ap.add_argument("--context-blocks", type=int, default=120)
    args = ap.parse_args()
    threads = use_streaming_threads(args.threads)
    system = ellsa()
    with torch.no_grad():
        cap = args.context_blocks or None
        inc = DuplexSession(system, max_action_tokens=16, context_blocks=cap)
        run(inc, 5)  # warm-up
        t, rows, grow, _ = run(inc, args.blocks)
        n = len(t)
        early = statistics.median(t[49:60])
        late = statistics.median(t[n - 10 :])
        print(
            f"incremental  {n} blocks, {threads} thread(s), context_blocks={cap}: median ms at "
            f"blocks 50-60 {early:.1f}, "
            f"at {n - 9}-{n} {late:.1f}; cache rows {rows[59]} -> {rows[-1]}; rss +{grow:.0f} MB"
        )
        ref = DuplexSession(system, backend="reprefill", max_action_tokens=16)
        m = args.reprefill_blocks
        rt, rrows, rgrow, at = run(ref, m, marks=(min(60, m), m))
        x, y = np.asarray(rrows[10:], float), np.asarray(rt[10:], float)
        slope, icpt = np.polyfit(x, y, 1)
        r2 = 1 - ((y - (slope * x + icpt)) ** 2).sum() / ((y - y.mean()) ** 2).sum()
        print(
            f"reprefill    {len(rt)} blocks: ms at block 20 {statistics.median(rt[15:25]):.1f}, at "
            f"block {len(rt)} {statistics.median(rt[-10:]):.1f}; context rows {rrows[-1]}; "
            f"{slope * 1000:.1f} ms per 1000 context rows (R^2 {r2:.3f}); rss +{rgrow:.0f} MB"
        )
        for k, (r, live) in sorted(at.items()):
            print(
                f"reprefill    block {k}: median ms (blocks {max(1, k - 9)}-{k}) "
                f"{statistics.median(rt[max(0, k - 10) : k]):.1f}, context rows {rrows[k - 1]}, "
                f"rss +{r:.0f} MB, live (after malloc_trim) +{live:.0f} MB, "
                f"{live / rrows[k - 1] * 1024:.0f} kB live per context row"
            )
        print(f"peak rss {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    print(f"incremental_rss_growth_mb: {grow:.0f}")
    print(f"reprefill_cost_linear_r2: {r2:.3f}")
    print(f"incremental_block{n}_over_block60: {late / early:.2f}")


if __name__ == "__main__":
    main()
