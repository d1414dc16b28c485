"""The session's streaming state: one dataclass, resettable per batch item, forkable.

Forced tokens are data: every item has a queue of rows (id, route, segment tag, block) that the
next model call feeds before anything else: the closing ids of a segment, the forced start token
of the next output segment, the last block's end token that goes in with the next block's rows.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import torch

from sa_moe.sequence.timeline import BlockEvents

from .behaviour import BargeIn

#: one forced row: (token id, route id, segment tag, block)
Row = tuple[int, int, int, int]


@dataclass
class StreamState:
    """Everything a stream remembers between blocks (B items).

    block: the next block's index; cache: the unified KV cache; forced: per item, rows to feed
    first; events: per item, what each block held (inputs and outputs; the re-prefill backend
    rebuilds its context from them); raws: per block, the raw input streams (re-encoding);
    behaviour: per item barge-in state; generator: the sampling RNG; frame_shapes: the shape
    of each camera's frames in the first block.
    """

    batch: int
    cache: Any
    generator: torch.Generator
    block: int = 0
    forced: list[list[Row]] = field(default_factory=list)
    events: list[list[BlockEvents]] = field(default_factory=list)
    raws: list[dict[str, Any]] = field(default_factory=list)
    behaviour: list[BargeIn] = field(default_factory=list)
    #: observation key -> the frame shape the stream started with (frames keep one size)
    frame_shapes: dict[str, tuple[int, ...]] = field(default_factory=dict)

    @classmethod
    def fresh(cls, batch: int, cache: Any, seed: int, keep_events: bool) -> StreamState:
        """A new stream of ``batch`` items."""
        st = cls(batch, cache, torch.Generator().manual_seed(seed))
        st.forced = [[] for _ in range(batch)]
        st.events = [[] for _ in range(batch)] if keep_events else []
        st.behaviour = [BargeIn() for _ in range(batch)]
        return st

    def push(self, item: int, rows: list[Row]) -> None:
        """Queue rows for ``item`` (fed by the next model call)."""
        self.forced[item].extend(rows)

    def take(self) -> list[list[Row]]:
        """Every item's queued rows, emptying the queues."""
        rows, self.forced = self.forced, [[] for _ in range(self.batch)]
        return rows

    def fork(self) -> StreamState:
        """An independent copy (cache cloned): explore a continuation without touching this one."""
        other = copy.copy(self)
        other.cache = self.cache.clone()
        other.generator = torch.Generator().set_state(self.generator.get_state())
        other.forced = [list(q) for q in self.forced]
        other.events = [list(e) for e in self.events]
        other.raws = list(self.raws)
        other.behaviour = [copy.copy(b) for b in self.behaviour]
        other.frame_shapes = dict(self.frame_shapes)
        return other
