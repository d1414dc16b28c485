"""Duplex session latency: 60 blocks of the tiny 2-expert `ellsa` against `tabletop` (64 px).

Runs the same spoken script (instruction at 0.2 s, a question at 20 s, a barge-in at 40 s) with
the incremental backend (unified KV cache + history windows, streaming encoder) and the
re-prefill backend (whole context and utterance re-encoded every block, the authors' way), then
prints per-stage latency, p50/p90 per block for each. Then the incremental backend again at 1 and
2 threads, on a quiet machine and beside one busy process (a pure-Python spin loop on a core, as
a simulator or camera driver would be), and last ``realtime_factor_p90`` at ``--threads``
(default ``auto``: ``sa_moe.runtime.threads``).

    python benchmarks/duplex_session.py [--blocks 60] [--threads auto] [--no-load-rows]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp

import numpy as np
import torch

from sa_moe.builders import ellsa
from sa_moe.runtime import STAGES, DuplexSession
from sa_moe.runtime.loop import Utterance, run_episode
from sa_moe.runtime.threads import streaming_threads


def _spin() -> None:  # a busy neighbour: one core at 100%
    x = 0
    while True:
        x += 1


def _episode(system, backend, script, synth, blocks):
    session = DuplexSession(system, backend=backend, max_action_tokens=32)
    rec, _ = run_episode(
        session,
        system.env,
        script,
        synthesize=lambda t, s: synth.synthesize(t, seed=s),
        seconds=blocks * system.layout.block_seconds,
        steps_per_action=2,
        progress=False,
    )
    return rec


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--blocks", type=int, default=60)
    ap.add_argument("--threads", default="auto")
    ap.add_argument("--no-load-rows", action="store_true", help="skip the 1/2-thread x load rows")
    args = ap.parse_args()
    threads = streaming_threads(args.threads)
    torch.set_num_threads(threads)
    system = ellsa(env="tabletop", overrides=["env.image_size=64", "+env.max_steps=100000"])
    synth = system.voice
    env = system.env
    script = [
        Utterance(0.2, env.instruction, "instruction"),
        Utterance(20.0, "What are you holding?", "query"),
        Utterance(40.0, "Hold it right there.", "interrupt"),
    ]
    reports = {}
    for backend in ("incremental", "reprefill"):
        rec = _episode(system, backend, script, synth, args.blocks)
        lat = np.array([[b.latency_ms[s] for s in STAGES] for b in rec.blocks])
        reports[backend] = (rec, lat)
        total = lat.sum(1)
        print(
            f"{backend:12s} blocks {len(rec.blocks)}  per block ms: p50 {np.percentile(total, 50):7.1f}"
            f"  p90 {np.percentile(total, 90):7.1f}  at block 10 {total[9]:7.1f}  at block {len(total)} "
            f"{total[-1]:7.1f}  malformed {rec.malformed_blocks}"
        )
        print(
            "             mean ms by stage: "
            + "  ".join(f"{s} {v:6.1f}" for s, v in zip(STAGES, lat.mean(0), strict=True))
        )
    rows = {}
    if not args.no_load_rows:
        for load in ("quiet", "busy"):
            spinner = None
            if load == "busy":
                spinner = mp.Process(target=_spin, daemon=True)
                spinner.start()
            try:
                for n in (1, 2):
                    torch.set_num_threads(n)
                    rec = _episode(system, "incremental", script, synth, args.blocks)
                    rows[(load, n)] = rec.latency["realtime_factor_p90"]
                    print(
                        f"incremental  {load:5s} {n} thread(s): realtime_factor_p90 {rows[(load, n)]:.3f}"
                    )
            finally:
                if spinner is not None:
                    spinner.terminate()
                    spinner.join()
        torch.set_num_threads(threads)
    env.close()
    inc, rep = reports["incremental"][1].sum(1), reports["reprefill"][1].sum(1)
    print(f"reprefill_over_incremental_p90: {np.percentile(rep, 90) / np.percentile(inc, 90):.2f}")
    print(f"reprefill_over_incremental_last_block: {rep[-1] / inc[-1]:.2f}")
    print(
        "reference: paper-size ELLSA on an A100: 854 ms per 1 s block (speech-to-speech), "
        "786 ms (speech-to-action); not measurable on these CPUs"
    )
    if rows:
        auto = streaming_threads("auto")
        print(
            f"busy_neighbour_realtime_factor_p90_at_auto_{auto}_threads: {rows[('busy', auto)]:.3f}"
        )
    rtf = reports["incremental"][0].latency
    print(f"threads: {threads}")
    print(f"realtime_factor_p50: {rtf['realtime_factor_p50']:.3f}")
    print(f"realtime_factor_p90: {rtf['realtime_factor_p90']:.3f}")


if __name__ == "__main__":
    main()
