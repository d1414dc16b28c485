"""The two ways a session turns a block into context: incremental (the unified KV cache, history
windows by eviction) and re-prefill (the authors': the whole context rebuilt every block, the
stateful input streams re-encoded from the start). Both sit behind one protocol, ``Backend``."""

from __future__ import annotations

import ctypes
from typing import Any, Protocol

import torch

from sa_moe.sequence import EpisodeTimeline
from sa_moe.sequence.timeline import BlockEvents

from .decoder import rows_of
from .errors import RuntimeSetupError
from .state import StreamState


def release_free_heap() -> None:
    """Hand the C heap's free memory back to the system (glibc ``malloc_trim``; else nothing)."""
    global _TRIM
    if _TRIM is None:
        try:
            _TRIM = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):  # not glibc
            _TRIM = False
    if _TRIM:
        _TRIM(0)


_TRIM: Any = None


class Backend(Protocol):
    """How a block's inputs reach the model."""

    name: str
    #: whether the session keeps every block's events and raw streams for this backend
    needs_history: bool

    def check_batch(self, batch: int) -> None:
        """Refuse a batch size the backend cannot run."""

    def reencode(self, state: StreamState, events: list[BlockEvents]) -> None:
        """In the encode stage: re-encode what the backend's context needs (or nothing)."""

    def prefill(self, state: StreamState, events: list[BlockEvents]) -> torch.Tensor:
        """Feed the block's rows up to the first output segment's start token; logits [B, V]."""

    def end_block(self, state: StreamState) -> None:
        """After the block's outputs: evict, or nothing."""


class IncrementalBackend:
    """Append each block's rows to the cache (queued forced rows first); evict by history."""

    name = "incremental"
    needs_history = False

    def __init__(self, session: Any, apply_history: bool = True) -> None:
        self.s = session
        self.apply_history = apply_history

    def check_batch(self, batch: int) -> None:
        return None

    def reencode(self, state: StreamState, events: list[BlockEvents]) -> None:
        return None

    def prefill(self, state: StreamState, events: list[BlockEvents]) -> torch.Tensor:
        s = self.s
        prompt = s.prompt if state.block == 0 else None
        forced = state.take()
        parts = []
        for i, ev in enumerate(events):
            start = int(state.cache.next_position[i]) + len(forced[i])
            parts.append(
                s.builder.block_rows(
                    ev, state.block, start, stop_at=s.first_output, prompt_ids=prompt
                )
            )
        n = max(len(f) + p.length for f, p in zip(forced, parts, strict=True))
        b = state.batch
        cols = {
            k: torch.zeros(b, n, dtype=torch.long)
            for k in ("input_ids", "expert_ids", "position_ids", "segment_ids", "block_ids")
        }
        embed = torch.zeros(b, n, dtype=torch.bool)
        live = torch.zeros(b, n, dtype=torch.long)
        last = []
        for i, (f, p) in enumerate(zip(forced, parts, strict=True)):
            k = len(f)
            if k:
                t = torch.tensor(f, dtype=torch.long).T
                cols["input_ids"][i, :k], cols["expert_ids"][i, :k] = t[0], t[1]
                cols["segment_ids"][i, :k], cols["block_ids"][i, :k] = t[2], t[3]
                cols["position_ids"][i, :k] = state.cache.next_position[i] + torch.arange(k)
            m = p.length
            for key in cols:
                if key != "block_ids":
                    cols[key][i, k : k + m] = getattr(p, key)[0]
            cols["block_ids"][i, k : k + m] = p.block_ids[0]  # -1 = prompt
            embed[i, k : k + m] = p.embed_mask[0]
            live[i, : k + m] = 1
            last.append(i * n + k + m - 1)
        embeds: dict[int, torch.Tensor] = {}
        for e in {e for p in parts for e in p.embeds}:
            embeds[e] = torch.cat([p.embeds[e] for p in parts if e in p.embeds])
        out = s.system.model(
            **cols, attention_mask=live, embed_mask=embed, embeds=embeds or None, cache=state.cache
        )
        return rows_of(out, s.first_route, last, "logits")

    def end_block(self, state: StreamState) -> None:
        if self.apply_history:
            state.cache.evict(lambda m: self.s.policy.keep_rows(m, state.block + 1))


class ReprefillBackend:
    """Rebuild the whole context every block (batch size 1), re-encoding stateful streams.

    What it keeps is bounded by its context: a block's content of a segment with a history
    window is forgotten once the window has passed it (the rebuilt context drops those rows
    anyway), the rebuilt context's logits are computed for its last row only (not
    ``[context rows, vocabulary]`` per expert every block), and the heap the block's rebuild
    freed goes back to the system (``malloc_trim``): every block's buffers are a little larger
    than the last block's, so glibc could reuse none of them and the resident memory grew about
    ten times faster than what the session holds.
    """

    name = "reprefill"
    needs_history = True

    def __init__(self, session: Any) -> None:
        self.s = session
        #: (segment name, history window) of every windowed segment, by the session's policy
        #: (its ``context_blocks`` cap included), so forgotten content follows the same rule
        pol = session.policy
        self.windows = [(n, w) for n, w in zip(pol.names[1:], pol.windows[1:]) if w is not None]

    def check_batch(self, batch: int) -> None:
        if batch != 1:
            raise RuntimeSetupError("the re-prefill backend runs batch size 1 (as the authors')")

    def reencode(self, state: StreamState, events: list[BlockEvents]) -> None:
        """The authors' way: every stateful input stream re-encoded from its start."""
        for seg, mod, raws in self.s.reencodable(state):
            per_block = mod.reencode(seg, raws)
            if per_block is not None:
                for k, ev in enumerate([*state.events[0], events[0]]):
                    ev.content[seg.name] = per_block[k][0]

    def prefill(self, state: StreamState, events: list[BlockEvents]) -> torch.Tensor:
        s = self.s
        state.take()  # the rebuilt context already holds every forced row
        history = state.events[0]
        self.forget(history, state.block)
        tl = EpisodeTimeline(blocks=[*history, events[0]], prompt_ids=s.prompt)
        batch = s.builder.build(tl, upto_block=state.block, prefix_of=s.first_output)
        state.cache = s.system.model.new_cache(1)
        model = s.system.model
        out = model(
            **batch.model_inputs(),
            cache=state.cache,
            block_ids=batch.block_ids.clamp(min=-1),
            segment_ids=batch.segment_ids,
            return_logits=False,
        )
        last = rows_of(out, s.first_route, [batch.length - 1], "hidden_states")
        return model.experts[s.first_route].logits(last)

    def forget(self, history: list[BlockEvents], block: int) -> None:
        """Drop the content that no context from ``block`` on reads: a windowed segment's content
        in blocks its window has passed (replaced, not edited: a snapshot may share the events)."""
        for k in range(len(history)):
            gone = [n for n, w in self.windows if k <= block - w and n in history[k].content]
            if gone:
                ev = history[k]
                keep = {n: v for n, v in ev.content.items() if n not in gone}
                history[k] = BlockEvents(keep, ev.flags)

    def end_block(self, state: StreamState) -> None:
        """Nothing to evict: the context is rebuilt every block."""

    def after_block(self, state: StreamState) -> None:
        """Outside the timed stages: give the freed heap back (glibc; a no-op elsewhere), so
        the baseline's memory follows its context and its latency is not charged for it."""
        release_free_heap()
