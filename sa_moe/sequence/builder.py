"""Timelines -> model inputs: ids, routes, shared positions, labels, embedding slots, spans.

For every timeline the builder lays out the full stream (prompt, then each block's segments,
each wrapped in its boundary tokens), numbers it with the shared token index (``position_ids``:
the index in the full stream, also for rows dropped later), applies the layout's history windows
relative to the last block built (``HistoryPolicy``: older image/action rows are dropped, their
neighbours keep their positions, exactly what the runtime's cache eviction leaves), and pads
the batch.

Training keeps every row instead (``mask_history=True``) and writes the windows into
``attn_mask``: the rows of block ``k`` attend to exactly the rows the windows keep while block
``k`` is built (the runtime's context at block ``k``), so one forward trains every block as it is
deployed, where dropping would leave the older blocks' images and actions (and their targets)
out.

Labels are aligned with the logits: ``labels[b, t]`` is the target of the logits at ``(b, t)``,
in the vocabulary of expert ``expert_ids[b, t]`` (-100 = no loss). Only output segments carry
targets: in ``<bot> t1 .. tn <eot>`` the ``<bot>`` position predicts ``t1``, ``tn`` predicts
``<eot>``, and ``<eot>`` predicts nothing (``<boa>`` is forced, never predicted); likewise
``<boa> a1 .. am <eoa>``. Inputs and the prompt never carry targets.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import torch

from sa_moe.errors import SaMoeError
from sa_moe.sequence import tokens as tk
from sa_moe.sequence.history import PROMPT_BLOCK, HistoryPolicy
from sa_moe.sequence.layout import PROMPT_SEGMENT, Segment, TimeBlockLayout
from sa_moe.sequence.timeline import BlockEvents, EpisodeTimeline
from sa_moe.sequence.tokens import SpecialTokenIds

IGNORE_INDEX = -100
PAD_BLOCK = -2
PAD_SEGMENT = -1

Span = tuple[int, int]


class SequenceBuildError(SaMoeError, ValueError):
    """A timeline that does not fit the layout (budget, missing content, unknown segment...)."""


@dataclass(frozen=True)
class EmbedSource:
    """Where a run of embedding rows comes from: item, block, segment, row count, expert index."""

    item: int
    block: int
    segment: str
    count: int
    expert: int


@dataclass
class SequenceBatch:
    """Model inputs for a batch; every tensor is [B, T] unless noted.

    input_ids: ids in the vocabulary of the routed expert (``pad_id`` at embedding slots/padding).
    expert_ids: route ids (index into the layout's ``experts``).
    position_ids: the shared token index of the full stream (never renumbered).
    attention_mask: 1 = real row, 0 = padding.
    embed_mask: True where the input vector is precomputed (``embeds``).
    embeds: expert index -> [M_e, hidden_e] vectors for the ``embed_mask`` rows routed to that
        expert, row-major (b, t) order; absent for an expert whose timelines gave placeholder
        counts (fill them from ``embed_sources``).
    labels: targets aligned with the logits (see module docstring).
    block_ids: block index of each row (-1 = prompt, -2 = padding).
    segment_ids: segment tag of each row (``layout.tag``; -1 = padding).
    spans: ``(item, block, segment_name) -> (start, end)`` row range, end exclusive, for every
        segment present (the prompt is ``(item, -1, "prompt")``).
    embed_sources: runs of embedding rows in row-major order.
    current_blocks: the block each item's history windows were applied for.
    experts: expert names in route-id order.
    attn_mask: bool [B, T, T] or None: True where row ``q`` may attend to row ``k`` beyond
        causality and padding (``mask_history``: each block's own history windows).
    """

    input_ids: torch.Tensor
    expert_ids: torch.Tensor
    position_ids: torch.Tensor
    attention_mask: torch.Tensor
    embed_mask: torch.Tensor
    embeds: dict[int, torch.Tensor]
    labels: torch.Tensor
    block_ids: torch.Tensor
    segment_ids: torch.Tensor
    spans: dict[tuple[int, int, str], Span]
    embed_sources: list[EmbedSource]
    current_blocks: list[int]
    experts: tuple[str, ...]
    attn_mask: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        """B."""
        return int(self.input_ids.shape[0])

    @property
    def length(self) -> int:
        """T."""
        return int(self.input_ids.shape[1])

    def model_inputs(self) -> dict[str, Any]:
        """Keyword arguments for ``SAMoE.forward`` (ids, routes, positions, masks, embeds)."""
        return {
            "input_ids": self.input_ids,
            "expert_ids": self.expert_ids,
            "position_ids": self.position_ids,
            "attention_mask": self.attention_mask,
            "embed_mask": self.embed_mask,
            "embeds": self.embeds or None,
            "attn_mask": self.attn_mask,
        }

    def cache_metadata(self) -> dict[str, torch.Tensor]:
        """``block_ids`` and ``segment_ids`` as the cache wants them."""
        return {"block_ids": self.block_ids, "segment_ids": self.segment_ids}

    def to(self, device: torch.device | str) -> SequenceBatch:
        """A copy with every tensor on ``device``."""
        move = {
            k: getattr(self, k).to(device)
            for k in (
                "input_ids", "expert_ids", "position_ids", "attention_mask", "embed_mask",
                "labels", "block_ids", "segment_ids",
            )
        }  # fmt: skip
        embeds = {e: t.to(device) for e, t in self.embeds.items()}
        return SequenceBatch(
            **move,
            embeds=embeds,
            spans=dict(self.spans),
            embed_sources=list(self.embed_sources),
            current_blocks=list(self.current_blocks),
            experts=self.experts,
            attn_mask=None if self.attn_mask is None else self.attn_mask.to(device),
        )


@dataclass
class _Stream:
    """One item's rows before windowing and padding (plain lists, full stream order)."""

    ids: list[int] = field(default_factory=list)
    expert: list[int] = field(default_factory=list)
    embed: list[bool] = field(default_factory=list)
    block: list[int] = field(default_factory=list)
    tag: list[int] = field(default_factory=list)
    label: list[int] = field(default_factory=list)
    spans: dict[tuple[int, str], Span] = field(default_factory=dict)
    chunks: list[tuple[int, int, int, str, torch.Tensor | int]] = field(default_factory=list)
    offset: int = 0  # position of the first row


class SequenceBuilder:
    """Builds ``SequenceBatch``es from ``EpisodeTimeline``s for one layout and its token ids.

    fill_ids: segment name -> ids (expert vocabulary) that stand in for an absent segment with
        ``fill="dummy_action"`` (the segment's modality encodes them: ``System.fill_ids``).
    padding_side: ``"right"`` (training) or ``"left"`` (batched generation).
    pad_id: input id written at padding and embedding slots.
    apply_history: drop rows outside the history windows (True: the inference context).
    loss_blocks: ``"all"``: targets in every kept output segment; ``"last"``: only in the last
        block built, the one whose context equals the runtime's exactly (older blocks were
        generated while rows now dropped were still visible).
    mask_history: keep every row and put the history windows into ``attn_mask`` per block
        (training: every block's targets with the context it has when deployed); overrides
        ``apply_history``.
    """

    def __init__(
        self,
        layout: TimeBlockLayout,
        token_ids: SpecialTokenIds,
        *,
        fill_ids: Mapping[str, Sequence[int]] | None = None,
        padding_side: Literal["left", "right"] = "right",
        pad_id: int = 0,
        apply_history: bool = True,
        loss_blocks: Literal["all", "last"] = "all",
        mask_history: bool = False,
    ) -> None:
        if padding_side not in ("left", "right"):
            raise ValueError(
                f"SequenceBuilder: padding_side must be 'left' or 'right', got {padding_side!r}"
            )
        if loss_blocks not in ("all", "last"):
            raise ValueError(
                f"SequenceBuilder: loss_blocks must be 'all' or 'last', got {loss_blocks!r}"
            )
        self.layout = layout
        self.token_ids = token_ids
        self.fill_ids = {k: tuple(int(i) for i in v) for k, v in (fill_ids or {}).items()}
        for name in self.fill_ids:
            layout.segment(name)
        self.padding_side = padding_side
        self.pad_id = int(pad_id)
        self.mask_history = bool(mask_history)
        self.apply_history = apply_history and not self.mask_history
        self.loss_blocks = loss_blocks
        self.policy = HistoryPolicy.from_layout(layout)
        for expert in layout.experts:
            for t in layout.special_tokens_for(expert):
                token_ids.id(expert, t)  # fail now, not in the middle of a batch

    # -- public -------------------------------------------------------------------------------
    def build(
        self,
        timelines: EpisodeTimeline | Sequence[EpisodeTimeline],
        *,
        upto_block: int | Sequence[int | None] | None = None,
        prefix_of: str | None = None,
    ) -> SequenceBatch:
        """Lay out, window and pad a batch.

        upto_block: the last block included, per item or for all (None = each timeline's last
            block). History windows are applied relative to it.
        prefix_of: end the last block right after the start token of this segment (e.g.
            ``"text_out"``: the context a decoder continues from, as the re-prefill backend uses).
        """
        if isinstance(timelines, EpisodeTimeline):
            timelines = [timelines]
        if not timelines:
            raise SequenceBuildError("SequenceBuilder.build: no timelines given")
        if upto_block is None or isinstance(upto_block, int):
            upto = [upto_block] * len(timelines)
        else:
            upto = list(upto_block)
            if len(upto) != len(timelines):
                raise SequenceBuildError(
                    f"SequenceBuilder.build: {len(upto)} upto_block values for {len(timelines)} timelines"
                )
        if prefix_of is not None:
            self.layout.segment(prefix_of)
        streams, currents = [], []
        for i, (tl, last) in enumerate(zip(timelines, upto, strict=True)):
            current = tl.num_blocks - 1 if last is None else int(last)
            if not 0 <= current < tl.num_blocks:
                raise SequenceBuildError(
                    f"SequenceBuilder.build: upto_block {current} outside timeline {i}'s blocks "
                    f"0..{tl.num_blocks - 1}"
                )
            streams.append(self._stream(tl, current, prefix_of, item=i))
            currents.append(current)
        return self._collate(streams, currents, self.apply_history)

    def block_rows(
        self,
        events: BlockEvents,
        block: int,
        start_position: int,
        *,
        stop_at: str | None = None,
        prompt_ids: Sequence[int] | None = None,
    ) -> SequenceBatch:
        """The rows the runtime appends for one block (B = 1), without rebuilding the history.

        Emits the block's segments in order, up to and including the start token of ``stop_at``
        (e.g. the first output segment, where decoding starts; None = the whole block), at positions
        ``start_position, start_position + 1, ...``. With ``prompt_ids`` the prompt segment comes
        first: pass them (possibly empty) on the stream's first call when the layout has a prompt,
        as ``build`` always emits the prompt segment. Equals the matching columns of ``build`` for the same
        timeline when ``start_position`` is where the block starts in the full stream.
        """
        if stop_at is not None:
            self.layout.segment(stop_at)
        st = _Stream(offset=int(start_position))
        if prompt_ids is not None:
            if self.layout.prompt is None:
                raise SequenceBuildError(
                    f"block_rows: prompt_ids given but layout {self.layout.name!r} has no prompt"
                )
            self._emit(st, self.layout.prompt, PROMPT_BLOCK, [int(i) for i in prompt_ids], 0)
        self._emit_block(st, events, int(block), stop_at, 0)
        return self._collate([st], [int(block)], apply_history=False)

    # -- one item -----------------------------------------------------------------------------
    def _stream(
        self, tl: EpisodeTimeline, current: int, prefix_of: str | None, item: int
    ) -> _Stream:
        layout = self.layout
        st = _Stream()
        if layout.prompt is not None:
            ids = tl.prompt_ids or ()
            self._emit(st, layout.prompt, PROMPT_BLOCK, list(ids), item)
        elif tl.prompt_ids:
            raise SequenceBuildError(
                f"timeline {item} has prompt_ids but layout {layout.name!r} has no prompt segment"
            )
        for b in range(current + 1):
            self._emit_block(st, tl.blocks[b], b, prefix_of if b == current else None, item)
        return st

    def _emit_block(
        self, st: _Stream, ev: BlockEvents, b: int, stop_at: str | None, item: int
    ) -> None:
        layout = self.layout
        known = {s.name for s in layout.segments}
        extra = set(ev.content) - known
        if extra:
            raise SequenceBuildError(
                f"timeline {item} block {b}: content for unknown segment(s) {sorted(extra)}; "
                f"layout {layout.name!r} has {sorted(known)}"
            )
        for seg in layout.segments:
            if seg.name == stop_at:
                self._emit_start(st, seg, b)
                return
            self._emit(st, seg, b, self._content(seg, ev, b, item), item)

    def _content(
        self, seg: Segment, ev: BlockEvents, block: int, item: int
    ) -> list[int] | torch.Tensor | int:
        """Content of one segment: ids (expert vocabulary, markers resolved), embeddings or a count."""
        where = f"timeline {item} block {block} segment {seg.name!r}"
        given = ev.content.get(seg.name)
        if not self.layout.is_active(seg):
            if given is not None:
                raise SequenceBuildError(
                    f"{where}: the segment is inactive in mode {self.layout.mode!r} and always "
                    f"holds its fill ({seg.fill}), but the timeline gives content; drop it or use "
                    "a layout in 'default' mode"
                )
            return self._fill(seg, where)
        if given is None:
            return self._fill(seg, where)
        if seg.content == "embeddings":
            if isinstance(given, torch.Tensor):
                self._check_budget(seg, range(given.shape[0]), where)
                return given
            if isinstance(given, int):
                self._check_budget(seg, range(given), where)
                return given
            raise SequenceBuildError(
                f"{where}: expected a [n, hidden] tensor or a count, got {type(given).__name__}"
            )
        if isinstance(given, torch.Tensor | int):
            raise SequenceBuildError(
                f"{where}: segment holds token ids, got {type(given).__name__}; give a list of ids"
            )
        ids = []
        for i in given:
            if isinstance(i, str):
                if i not in seg.markers:
                    raise SequenceBuildError(
                        f"{where}: {i!r} is not a marker of the segment (markers: "
                        f"{list(seg.markers)}); give ids or one of its markers"
                    )
                ids.append(self.token_ids.id(seg.expert, i))
            else:
                ids.append(int(i) + seg.id_offset)
        return self._check_budget(seg, ids, where)

    def _fill(self, seg: Segment, where: str) -> list[int] | int:
        if seg.fill == "empty":
            return 0 if seg.content == "embeddings" else []
        if seg.fill == "silence":
            return [self.token_ids.id(seg.expert, tk.SILENCE)]
        if seg.fill == "dummy_action":
            if seg.name not in self.fill_ids:
                raise SequenceBuildError(
                    f"{where}: no content given and the fill is the segment's fill value "
                    f"{seg.fill_value}, but the builder has no fill_ids[{seg.name!r}]; build it "
                    "from a System (system.sequence_builder()) or pass fill_ids="
                )
            return list(self.fill_ids[seg.name])
        raise SequenceBuildError(
            f"{where}: content is required (fill=None) but the timeline has none"
        )

    @staticmethod
    def _check_budget(seg: Segment, items: Sequence[Any], where: str) -> Any:
        if seg.budget is not None and seg.unit != "frames" and len(items) > seg.budget:
            raise SequenceBuildError(
                f"{where}: {len(items)} {seg.unit} exceed the budget of {seg.budget} per block; "
                "split the content over more blocks or raise the segment's budget"
            )
        return items

    def _emit_start(self, st: _Stream, seg: Segment, block: int) -> None:
        n = len(st.ids)
        st.ids.append(self.token_ids.id(seg.expert, seg.start_token))
        st.expert.append(self.layout.expert_index(seg.expert))
        st.embed.append(False)
        st.block.append(block)
        st.tag.append(self.layout.tag(seg.name))
        st.label.append(IGNORE_INDEX)
        st.spans[(block, seg.name)] = (n, n + 1)

    def _emit(
        self,
        st: _Stream,
        seg: Segment,
        block: int,
        content: list[int] | torch.Tensor | int,
        item: int,
    ) -> None:
        e = self.layout.expert_index(seg.expert)
        tag = self.layout.tag(seg.name)
        start_id = self.token_ids.id(seg.expert, seg.start_token)
        end_id = self.token_ids.id(seg.expert, seg.end_token)
        n0 = len(st.ids)
        if isinstance(content, list):
            body = content
            embed = [False] * len(body)
        else:
            m = content if isinstance(content, int) else int(content.shape[0])
            body = [self.pad_id] * m
            embed = [True] * m
            st.chunks.append((e, block, tag, seg.name, content))
        ids = [start_id, *body, end_id]
        st.ids += ids
        st.embed += [False, *embed, False]
        st.expert += [e] * len(ids)
        st.block += [block] * len(ids)
        st.tag += [tag] * len(ids)
        if seg.is_output:
            st.label += [*ids[1:], IGNORE_INDEX]
        else:
            st.label += [IGNORE_INDEX] * len(ids)
        st.spans[(block, seg.name)] = (n0, len(st.ids))

    # -- batch --------------------------------------------------------------------------------
    def _collate(
        self, streams: list[_Stream], currents: list[int], apply_history: bool
    ) -> SequenceBatch:
        rows = []
        for st, cur in zip(streams, currents, strict=True):
            block = torch.tensor(st.block, dtype=torch.long)
            tag = torch.tensor(st.tag, dtype=torch.long)
            if apply_history:
                keep = self.policy.keep(block, tag, cur)
            else:
                keep = torch.ones_like(block, dtype=torch.bool)
            label = torch.tensor(st.label, dtype=torch.long)
            if self.loss_blocks == "last":
                label = torch.where(block == cur, label, IGNORE_INDEX)
            rows.append(
                {
                    "input_ids": torch.tensor(st.ids, dtype=torch.long)[keep],
                    "expert_ids": torch.tensor(st.expert, dtype=torch.long)[keep],
                    "position_ids": (torch.arange(len(st.ids)) + st.offset)[keep],
                    "embed_mask": torch.tensor(st.embed, dtype=torch.bool)[keep],
                    "labels": label[keep],
                    "block_ids": block[keep],
                    "segment_ids": tag[keep],
                    "_new_index": torch.cumsum(keep.long(), 0) - 1,
                    "_keep": keep,
                }
            )
        T = max(int(r["input_ids"].shape[0]) for r in rows)
        B = len(rows)
        pads = {
            "input_ids": self.pad_id,
            "expert_ids": 0,
            "position_ids": 0,
            "embed_mask": False,
            "labels": IGNORE_INDEX,
            "block_ids": PAD_BLOCK,
            "segment_ids": PAD_SEGMENT,
        }
        out = {
            k: torch.full((B, T), v, dtype=torch.bool if k == "embed_mask" else torch.long)
            for k, v in pads.items()
        }
        attention = torch.zeros(B, T, dtype=torch.long)
        spans: dict[tuple[int, int, str], Span] = {}
        for i, (r, st) in enumerate(zip(rows, streams, strict=True)):
            n = int(r["input_ids"].shape[0])
            off = T - n if self.padding_side == "left" else 0
            for k in pads:
                out[k][i, off : off + n] = r[k]
            attention[i, off : off + n] = 1
            keep, new_index = r["_keep"], r["_new_index"]
            for (blk, name), (s, e) in st.spans.items():
                if bool(keep[s]):
                    s2 = int(new_index[s]) + off
                    spans[(i, blk, name)] = (s2, s2 + (e - s))
        embeds, sources = self._embeds(streams, currents, apply_history)
        attn_mask = None
        if self.mask_history:
            attn_mask = self._history_mask(out["block_ids"], out["segment_ids"], currents)
        return SequenceBatch(
            input_ids=out["input_ids"],
            expert_ids=out["expert_ids"],
            position_ids=out["position_ids"],
            attention_mask=attention,
            embed_mask=out["embed_mask"],
            embeds=embeds,
            labels=out["labels"],
            block_ids=out["block_ids"],
            segment_ids=out["segment_ids"],
            spans=spans,
            embed_sources=sources,
            current_blocks=list(currents),
            experts=self.layout.experts,
            attn_mask=attn_mask,
        )

    def _history_mask(
        self, block: torch.Tensor, tag: torch.Tensor, currents: list[int]
    ) -> torch.Tensor:
        """bool [B, T, T]: row q may see row k when the windows keep k while q's block is built.

        block, tag: [B, T] (padding -2 / -1). The prompt (block -1) and padding rows see
        everything causality allows; a key row's own window decides per query block.
        """
        B, T = block.shape
        n = max(currents) + 1 if currents else 1
        cur = torch.arange(n).view(n, 1, 1)  # one row per query block
        seen = self.policy.keep(block[None].expand(n, B, T), tag[None].expand(n, B, T), cur)
        seen = seen | (block < 0)[None]  # the prompt and padding stay visible as keys
        q = block.clamp(min=0)  # [B, T] the query's block (prompt/padding: block 0's view)
        # out[b, t, k] = seen[q[b, t], b, k]
        out = seen.permute(1, 0, 2).gather(1, q[:, :, None].expand(B, T, T))
        out |= (block < 0)[:, :, None]  # prompt and padding queries: causal only
        return out

    def _embeds(
        self, streams: list[_Stream], currents: list[int], apply_history: bool
    ) -> tuple[dict[int, torch.Tensor], list[EmbedSource]]:
        per_expert: dict[int, list[torch.Tensor | int]] = {}
        sources: list[EmbedSource] = []
        for i, (st, cur) in enumerate(zip(streams, currents, strict=True)):
            for e, block, tag, name, content in st.chunks:
                if apply_history and not self.policy.keeps(block, tag, cur):
                    continue
                count = content if isinstance(content, int) else int(content.shape[0])
                sources.append(EmbedSource(i, block, name, count, e))
                per_expert.setdefault(e, []).append(content)
        embeds: dict[int, torch.Tensor] = {}
        for e, parts in per_expert.items():
            tensors = [p for p in parts if isinstance(p, torch.Tensor)]
            counts = [p for p in parts if not isinstance(p, torch.Tensor) and p > 0]
            name = self.layout.experts[e]
            if tensors and counts:
                raise SequenceBuildError(
                    f"expert {name!r}: some timelines give speech embeddings and others "
                    "placeholder counts; give tensors everywhere or counts everywhere in one batch"
                )
            if not tensors:
                continue
            widths = {int(t.shape[1]) for t in tensors}
            if len(widths) > 1:
                raise SequenceBuildError(
                    f"expert {name!r}: embeddings of different widths {sorted(widths)} in one "
                    "batch; all must match the expert's hidden size"
                )
            embeds[e] = torch.cat(tensors, dim=0)
        return embeds, sources


__all__ = [
    "IGNORE_INDEX",
    "PAD_BLOCK",
    "PAD_SEGMENT",
    "PROMPT_SEGMENT",
    "EmbedSource",
    "SequenceBatch",
    "SequenceBuildError",
    "SequenceBuilder",
]
