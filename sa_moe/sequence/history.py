"""History windows: which rows of the stream stay in context while a block is being built.

One ``HistoryPolicy`` serves both sides, so training and inference see the same context:

- the builder drops the rows it rejects when it lays out a training sequence that ends at block
  ``k`` (``current_block = k``), keeping the survivors' original positions;
- the runtime evicts cached K/V rows with the same rule:
  ``cache.evict(lambda meta: policy.keep_rows(meta, current_block=k))``.

The rule, for a row of block ``b`` in a segment with window ``w`` (``Segment.history``)::

    keep  <=>  w is None  or  b > current_block - w        (i.e. b in [current - w + 1, current])

so ``w = 2`` keeps the previous block's and the current block's rows, ``w = 1`` only the current
block's. ELLSA as released keeps speech and text forever (``w = None``) and images and actions
with ``w = 2``: while block ``k`` is built its context holds the images of blocks ``k-1`` and
``k`` (the released vision queue of 2 frames) and the action tokens of block ``k-1`` (the
released action queue of 1 chunk) plus the action tokens block ``k`` is generating. Evicting
with ``current_block = k`` before or after appending block ``k`` gives the same cache, since
rows of block ``k`` are always kept. The prompt (block -1) is never evicted. Rows whose segment
tag is negative (padding) are kept: they are masked out anyway.

The policy makes the *row sets* equal. Numerically, a cached runtime's surviving K/V rows were
computed while rows evicted since were still visible (at layers > 0), whereas a training
sequence laid out by the builder never saw them; only a backend that re-prefills the windowed
context every block (the authors' way, ``SequenceBuilder.build(..., prefix_of="text_out")``)
reproduces the training activations exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import torch

if TYPE_CHECKING:
    from sa_moe.sequence.layout import TimeBlockLayout

#: Stand-in for "keep everything" in the window table.
KEEP_ALL = -1
#: ``block_ids`` value of the system prompt rows.
PROMPT_BLOCK = -1


class HasBlockAndSegment(Protocol):
    """Cache-row metadata: ``block`` and ``segment`` LongTensors [B, N] (``RowMeta`` has them)."""

    block: torch.Tensor
    segment: torch.Tensor


class HistoryPolicy:
    """Per-segment-tag history windows (None = keep all) and the keep rule of the module doc."""

    def __init__(self, windows: Sequence[int | None], names: Sequence[str] | None = None) -> None:
        for tag, w in enumerate(windows):
            if w is not None and w < 1:
                raise ValueError(
                    f"HistoryPolicy: window of segment tag {tag} is {w}; use >= 1 blocks "
                    "(the block being built is always kept) or None (keep all)"
                )
        self.windows: tuple[int | None, ...] = tuple(windows)
        self.names = (
            tuple(names) if names is not None else tuple(str(i) for i in range(len(windows)))
        )
        self._table = torch.tensor(
            [KEEP_ALL if w is None else w for w in self.windows], dtype=torch.long
        )

    @classmethod
    def from_layout(cls, layout: TimeBlockLayout) -> HistoryPolicy:
        """Windows indexed by the layout's segment tags (0 = prompt, kept forever)."""
        windows: list[int | None] = [None]
        windows += [s.history for s in layout.segments]
        names = ["prompt", *(s.name for s in layout.segments)]
        return cls(windows, names)

    def capped(self, blocks: int) -> HistoryPolicy:
        """The policy with every segment's window at most ``blocks`` (``None`` -> ``blocks``);
        the prompt (tag 0) stays forever. A session's bounded context: rows older than
        ``blocks`` blocks leave, so a long session's cost and memory stay flat."""
        if isinstance(blocks, bool) or not isinstance(blocks, int) or blocks < 1:
            raise ValueError(
                f"HistoryPolicy.capped: blocks={blocks!r}; give a whole number of blocks >= 1 "
                "(or no cap: keep the layout's windows)"
            )
        windows = [self.windows[0]] + [
            blocks if w is None else min(w, blocks) for w in self.windows[1:]
        ]
        return HistoryPolicy(windows, self.names)

    def keeps(self, block: int, segment_tag: int, current_block: int) -> bool:
        """Scalar form of ``keep`` (one row)."""
        if segment_tag < 0:
            return True
        w = self._window(segment_tag)
        return w is None or block > current_block - w

    def keep(
        self, block: torch.Tensor, segment: torch.Tensor, current_block: int | torch.Tensor
    ) -> torch.Tensor:
        """BoolTensor of ``block``'s shape: True for rows that stay in context.

        block, segment: LongTensors of the same shape (e.g. [B, N]); current_block: an int or a
        LongTensor [B] (one current block per batch item, broadcast over the last dim).
        """
        if block.shape != segment.shape:
            raise ValueError(
                f"HistoryPolicy.keep: block {tuple(block.shape)} and segment "
                f"{tuple(segment.shape)} must have the same shape"
            )
        n = len(self.windows)
        if segment.numel() and int(segment.max()) >= n:
            raise ValueError(
                f"HistoryPolicy.keep: segment tag {int(segment.max())} unknown (this policy has "
                f"tags 0..{n - 1}: {list(self.names)}); build the policy from the same layout"
            )
        current = torch.as_tensor(current_block, dtype=torch.long, device=block.device)
        if current.ndim == 1 and block.ndim >= 2:
            current = current.view(-1, *([1] * (block.ndim - 1)))
        table = self._table.to(block.device)
        w = table[segment.clamp(min=0)]
        keep = (w == KEEP_ALL) | (block > current - w)
        return keep | (segment < 0)

    def keep_rows(
        self, meta: HasBlockAndSegment, current_block: int | torch.Tensor
    ) -> torch.Tensor:
        """``keep(meta.block, meta.segment, current_block)``: the predicate for ``cache.evict``."""
        return self.keep(meta.block, meta.segment, current_block)

    def kept_blocks(self, segment_tag: int, current_block: int) -> range | None:
        """Blocks of a segment kept while ``current_block`` is built (None = all blocks)."""
        w = self._window(segment_tag)
        return None if w is None else range(max(0, current_block - w + 1), current_block + 1)

    def _window(self, tag: int) -> int | None:
        if not 0 <= tag < len(self.windows):
            raise ValueError(
                f"HistoryPolicy: segment tag {tag} unknown (tags 0..{len(self.windows) - 1}: "
                f"{list(self.names)})"
            )
        return self.windows[tag]

    def __repr__(self) -> str:
        pairs = ", ".join(f"{n}={w}" for n, w in zip(self.names, self.windows, strict=True))
        return f"HistoryPolicy({pairs})"
