"""Speech output: synthesis time per block against the block length, first-audio latency.

Text chunks go through the embedded default (``UnitSynthesizer`` at its default sizes: unit LM
256 wide, 4 layers; 32 Griffin-Lim iterations) and the espeak-ng cascade, one torch thread, at
1 s blocks (8 text ids per block) and 0.48 s blocks (4 ids). The untrained LM is made to generate
exactly the number of units a trained one would (``<eoc>`` disabled, ``max_units_per_chunk`` set
per chunk), so every block pays the real work:

- ``answers``: validation QA answers one after another, each cut into its blocks' chunks; each
  chunk generates the units of its words in the answer's espeak render (``answer_chunk_units``),
  blocks of silence drain the backlog before the next answer: what a session sees;
- ``steady``: every block a full chunk of 2 s of units (8 ids ~ 2 s, the paper): the LM never
  rests and the backlog grows (the worst case).

Per block: seconds of compute; real-time factor = compute / block length; first-audio latency =
the compute of an answer's first block (its text in -> its first audio out), the median.

    python benchmarks/speech_output.py [--answers 12] [--blocks 12] [--hidden 64]

Last line: ``speech_output_rtf_p90: X`` (embedded default, ``answers``, 1 s blocks; target
<= 0.5 on one core).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def _answer_streams(n: int, ids_per_block: int):
    """(hidden, ids, words, units to generate) per block of ``n`` validation answers."""
    from sa_moe.plugins.speech_out.units import UnitCodebook, answer_texts
    from sa_moe.plugins.text.tokenizer import TextTokenizer
    from sa_moe.train.stage3 import AnswerTargets, answer_chunk_units

    tok, targets = TextTokenizer.default(), AnswerTargets(UnitCodebook.default())
    blocks, firsts = [], []
    for text in answer_texts("validation")[:n]:
        ids = tok.encode(text)
        chunks = [ids[i : i + ids_per_block] for i in range(0, len(ids), ids_per_block)]
        units = answer_chunk_units(targets(text), tok, text, chunks)
        firsts.append(len(blocks))
        for c, u in zip(chunks, units, strict=True):
            blocks.append((c, tok.decode(c), len(u)))
        spoken = sum(len(u) for u in units)
        drain = -(-spoken // max(1, round(25 * ids_per_block / 8))) - len(chunks) + 1
        blocks += [None] * max(1, drain)  # silence until the backlog is spoken (and one more)
    return blocks, firsts


def _run(so, blocks, block_s: float, hidden: int) -> np.ndarray:
    g = torch.Generator().manual_seed(0)
    so.start(1, block_seconds=block_s)
    times = []
    for b in blocks:
        if b is None:
            t = time.perf_counter()
            so.step(None)
        else:
            ids, words, n_units = b
            h = torch.randn(len(ids), hidden, generator=g)
            so.max_units_per_chunk = n_units
            t = time.perf_counter()
            so.step(h, ids, words=words)
        times.append(time.perf_counter() - t)
    return np.array(times)


def main(argv: list[str] | None = None) -> float:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--answers", type=int, default=12)
    p.add_argument("--blocks", type=int, default=12, help="blocks of the steady stream")
    p.add_argument("--hidden", type=int, default=64, help="speech expert width (tiny: 64)")
    p.add_argument("--n-iter", type=int, default=32)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    from sa_moe.plugins.speech_out.cascade import EspeakCascade
    from sa_moe.plugins.speech_out.embedded import UnitSynthesizer

    rows = []
    for block_s, ids_per_block in ((1.0, 8), (0.48, 4)):
        so = UnitSynthesizer(hidden_size=a.hidden, text_vocab=2048, n_iter=a.n_iter)
        with torch.no_grad():
            so.head.bias[so.eoc] = -1e4  # chunk lengths come from max_units_per_chunk
        cas = EspeakCascade(block_seconds=block_s, cache=False)
        answers, firsts = _answer_streams(a.answers, ids_per_block)
        steady = [
            (
                list(range(k, k + ids_per_block)),
                "the red block is on the plate",
                round(50 * ids_per_block / 8),
            )
            for k in range(a.blocks)
        ]
        _run(so, answers[:4], block_s, a.hidden)  # warm-up
        for stream, blocks in (("answers", answers), ("steady", steady)):
            t = _run(so, blocks, block_s, a.hidden)
            first = np.median(t[firsts]) if stream == "answers" else t[0]
            rows.append(("embedded_units", stream, block_s, t, first, so.backlog()))
        _run(cas, answers[:4], block_s, a.hidden)
        t = _run(cas, answers, block_s, a.hidden)
        rows.append(("espeak_cascade", "answers", block_s, t, np.median(t[firsts]), cas.backlog()))
    print(
        f"one thread; hidden {a.hidden}; {a.n_iter} Griffin-Lim iterations; {a.answers} answers "
        f"({len(answers)} blocks at 0.48 s); steady: {a.blocks} blocks"
    )
    print(
        f"{'output':15s} {'stream':8s} {'block s':>7s} {'ms p50':>7s} {'ms p90':>7s} "
        f"{'rtf p50':>7s} {'rtf p90':>7s} {'first audio ms':>14s} {'backlog':>7s}"
    )
    for name, stream, bs, t, first, backlog in rows:
        rtf = t / bs
        print(
            f"{name:15s} {stream:8s} {bs:7.2f} {np.median(t) * 1e3:7.1f} "
            f"{np.percentile(t, 90) * 1e3:7.1f} {np.median(rtf):7.3f} {np.percentile(rtf, 90):7.3f} "
            f"{first * 1e3:14.1f} {backlog:7d}"
        )
    p90 = {(n, s, bs): np.percentile(t / bs, 90) for n, s, bs, t, _, _ in rows}
    e1, e48 = p90[("embedded_units", "answers", 1.0)], p90[("embedded_units", "answers", 0.48)]
    print(f"rtf p90 0.48 s / 1 s blocks (embedded, answers): {e48 / e1:.2f}")
    print(
        f"rtf p90 embedded / cascade (answers, 1 s): {e1 / p90[('espeak_cascade', 'answers', 1.0)]:.1f}"
    )
    print(f"speech_output_rtf_p90: {e1:.3f}")
    return float(e1)


if __name__ == "__main__":
    main()
