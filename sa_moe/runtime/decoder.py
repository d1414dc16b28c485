"""Output segments of one block, decoded in layout order, for any output modality.

For each output segment: its start token is forced (queued), the queue is fed, ids are generated
(constrained to the modality's ``allowed_ids``) until the end token or one of the modality's stop
markers or the budget; the segment is closed (a stop marker is followed by the end token, a
budget overrun gets the end token forced, an empty segment that fills with ``<|silence|>`` gets
it inserted; each repair is named); content ids not fed yet are fed at once (their hidden states
belong to the block) and the end token is queued, so it goes in with the next model call. An
output segment that is inactive in the layout's mode is forced to its fill. The modality decodes
the content (``Modality.decode``): words, actions, anything a plugin's output carries.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from sa_moe.modality import Decoded
from sa_moe.model import decode
from sa_moe.sequence import tokens as tk
from sa_moe.sequence.layout import Segment

from .errors import RuntimeSetupError
from .state import Row, StreamState


@dataclass(frozen=True)
class OutputSpec:
    """The ids and routes one output segment decodes with (derived once from the System)."""

    segment: Segment
    modality: Any
    route: int
    tag: int
    start: int
    end: int
    stops: tuple[int, ...]
    allowed: torch.Tensor | None
    max_new: int
    fill: tuple[int, ...] | None
    active: bool


def output_specs(system: Any, max_frame_tokens: int) -> list[OutputSpec]:
    """One ``OutputSpec`` per output segment of ``system.layout`` (in block order)."""
    lay, ids = system.layout, system.token_ids
    first = lay.segments.index(lay.output_segments[0])
    late = [s.name for s in lay.segments[first:] if not s.is_output]
    if late:
        raise RuntimeSetupError(
            f"layout {lay.name!r}: input segment(s) {late} come after the first output segment "
            f"{lay.output_segments[0].name!r}; a duplex session feeds a block's inputs before it "
            "decodes, so put every input segment before the outputs"
        )
    specs = []
    for seg in lay.output_segments:
        mod = system.modality(seg.name)
        if mod is None:
            raise RuntimeSetupError(
                f"output segment {seg.name!r} has modality {seg.modality!r}, but the experiment "
                f"builds no such modality; add modalities.{seg.modality} (`sa-moe plugins --kind "
                "modality` lists them)"
            )
        max_new = mod.max_new_ids(seg, max_frame_tokens)
        if max_new < 1:
            raise RuntimeSetupError(
                f"output segment {seg.name!r} may generate {max_new} ids per block; its budget "
                "(or max_action_tokens for a frame budget) must be >= 1"
            )
        fill = system.fill_ids.get(seg.name)
        if seg.fill == "silence":
            fill = (ids.id(seg.expert, tk.SILENCE),)
        specs.append(
            OutputSpec(
                segment=seg,
                modality=mod,
                route=lay.expert_index(seg.expert),
                tag=lay.tag(seg.name),
                start=ids.id(seg.expert, seg.start_token),
                end=ids.id(seg.expert, seg.end_token),
                stops=tuple(ids.id(seg.expert, m) for m in mod.stop_markers(seg)),
                allowed=mod.allowed_ids(seg),
                max_new=max_new,
                fill=tuple(fill) if fill is not None else None,
                active=lay.is_active(seg),
            )
        )
    return specs


def feed(model: Any, state: StreamState, rows: list[list[Row]]) -> tuple[Any, list[int]]:
    """Feed per-item rows (left-aligned, padded at the end) through the model into the cache.

    Returns the output and, per item, the flat index (b * L + t) of its last row (-1: none).
    """
    b = state.batch
    n = max(len(r) for r in rows)
    cols = torch.zeros(4, b, n, dtype=torch.long)
    live = torch.zeros(b, n, dtype=torch.long)
    for i, r in enumerate(rows):
        if r:
            cols[:, i, : len(r)] = torch.tensor(r, dtype=torch.long).T
            live[i, : len(r)] = 1
    pos = state.cache.next_position[:, None] + torch.arange(n)
    out = model(
        input_ids=cols[0],
        expert_ids=cols[1],
        position_ids=pos,
        attention_mask=live,
        cache=state.cache,
        block_ids=cols[3],
        segment_ids=cols[2],
    )
    last = [i * n + len(r) - 1 if r else -1 for i, r in enumerate(rows)]
    return out, last


def rows_of(out: Any, expert: int, flat: list[int], what: str) -> torch.Tensor:
    """``what`` ("logits" or "hidden_states") of ``expert`` at the given flat positions."""
    idx = out.index[expert]
    pos = torch.searchsorted(idx, torch.tensor(flat, dtype=torch.long)).clamp(max=len(idx) - 1)
    return getattr(out, what)[expert][pos]


class OutputDecoder:
    """Decodes a block's output segments (see the module docstring)."""

    def __init__(self, system: Any, specs: list[OutputSpec], sampling: dict[str, Any]) -> None:
        self.model = system.model
        self.specs = specs
        self.sampling = sampling

    def __call__(self, state: StreamState, logits: torch.Tensor) -> list[dict[str, Decoded]]:
        """logits [B, V]: at the first output segment's start token (already fed)."""
        b, blk = state.batch, state.block
        result: list[dict[str, Decoded]] = [{} for _ in range(b)]
        for k, sp in enumerate(self.specs):
            seg = sp.segment
            if k > 0:
                for i in range(b):
                    state.push(i, [(sp.start, sp.route, sp.tag, blk)])
            if not sp.active:  # inactive in this mode: always its fill, forced
                content = list(sp.fill or ())
                for i in range(b):
                    state.push(i, [(x, sp.route, sp.tag, blk) for x in (*content, sp.end)])
                    result[i][seg.name] = self._decoded(sp, content, [], None)
                continue
            if k > 0:
                out, last = feed(self.model, state, state.take())
                logits = rows_of(out, sp.route, last, "logits")
            res = decode(
                self.model,
                state.cache,
                expert=sp.route,
                logits=logits,
                max_new_tokens=sp.max_new,
                allowed_ids=sp.allowed,
                stop_ids=[sp.end, *sp.stops],
                generator=state.generator,
                block=blk,
                segment=sp.tag,
                **self.sampling,
            )
            closing, contents, problems = [], [], []
            for i in range(b):
                gen = res.item(i)
                c, unfed, p = _close(sp, gen)
                contents.append(c)
                problems.append(p)
                closing.append(unfed)
            hidden = res.hidden.clone()
            now = [[(x, sp.route, sp.tag, blk) for x in u[:-1]] for u in closing]
            if any(now):  # content ids still unfed: feed them now, their states belong here
                out, last = feed(self.model, state, now)
                h = rows_of(out, sp.route, [max(x, 0) for x in last], "hidden_states")
                for i, u in enumerate(closing):
                    n_fed = len(res.item(i)) - 1
                    if len(u) == 2 and u[0] not in sp.stops and n_fed < hidden.shape[1]:
                        hidden[i, n_fed] = h[i]
            for i in range(b):
                state.push(i, [(sp.end, sp.route, sp.tag, blk)])
                result[i][seg.name] = self._decoded(sp, contents[i], problems[i], hidden[i])
        return result

    def _decoded(
        self, sp: OutputSpec, content: list[int], problems: list[str], hidden: Any
    ) -> Decoded:
        d = sp.modality.decode(sp.segment, content)
        d.problems = problems + d.problems
        if sp.fill is not None and list(content) == list(sp.fill):
            d.is_fill = True
        d.hidden = None if hidden is None else hidden[: _leading_content(content, sp)]
        return d


def _close(sp: OutputSpec, gen: list[int]) -> tuple[list[int], list[int], list[str]]:
    """(content ids, ids to feed: the unfed ones then the end token, problems)."""
    seg, last = sp.segment, gen[-1]
    if last == sp.end:
        if len(gen) == 1 and seg.fill == "silence" and sp.fill:
            return (
                [*sp.fill],
                [*sp.fill, sp.end],
                [f"empty {seg.name} segment: {tk.SILENCE} inserted before {seg.end_token}"],
            )
        return gen[:-1], [sp.end], []
    if last in sp.stops:
        return gen, [last, sp.end], []
    return (
        gen,
        [last, sp.end],
        [f"missing {seg.end_token} after {len(gen)} {seg.name} ids: {seg.end_token} forced"],
    )


def _leading_content(content: list[int], sp: OutputSpec) -> int:
    """Ids before the first stop marker (the words of a text segment)."""
    for n, x in enumerate(content):
        if x in sp.stops:
            return n
    return len(content)
