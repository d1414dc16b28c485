"""Hand-made episode records for the metric tests, built from times in seconds."""

from __future__ import annotations

import math

from sa_moe.eval.records import Block, EvalEpisode, Reference, Speech


def make_episode(
    task: str,
    lines: list[tuple[str, float, float, str]],
    *,
    said: dict[float, str] | None = None,
    acting: list[tuple[float, float]] = (),
    block: float = 1.0,
    seconds: float = 10.0,
    references: list[Reference] | None = None,
    fields: dict | None = None,
    seed: int = 0,
    travel: dict[float, float] | None = None,
    **kw,
) -> EvalEpisode:
    """An episode of ``seconds`` in blocks of ``block`` s: ``said`` maps a block start [s] to its
    words; ``acting`` lists [from, to) spans whose blocks act; ``travel`` maps a block start to
    the end-effector path length in it [m] (every block has an eef reading)."""
    n = int(math.ceil(seconds / block - 1e-9))
    said = {_index(t, block): w for t, w in (said or {}).items()}
    travel = {_index(t, block): m for t, m in (travel or {}).items()}
    blocks = []
    for k in range(n):
        t = round(k * block, 6)
        blocks.append(
            Block(
                t=t,
                said=said.get(k, ""),
                acting=any(a - 1e-9 <= t < b - 1e-9 for a, b in acting),
                eef=[0.0, 0.0, 0.0],
                travel=travel.get(k, 0.0),
            )
        )
    return EvalEpisode(
        task=task,
        seed=seed,
        block_seconds=block,
        speech=[Speech(text, a, b, kind) for text, a, b, kind in lines],
        references=references or [],
        blocks=blocks,
        fields=fields or {},
        **kw,
    )


def _index(t: float, block: float) -> int:
    k = round(t / block)
    assert abs(k * block - t) < 1e-6, f"{t} s is not a block start at {block} s blocks"
    return k
