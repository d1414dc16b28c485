"""Generated ids of one block -> what the model said and did, with every problem named.

The runtime decodes a block's text segment (after the forced ``<|text_start|>``, until
``<|text_end|>``) and its action segment (after the forced ``<|action_start|>``, until
``<|action_end|>``) and hands both id lists to ``BlockParser.parse``. The result never raises:
malformed output (a missing end token, an id outside the FAST range, a decode failure) is
repaired as far as it safely can be and listed in ``BlockParse.problems``, so a streaming
session can log it and carry on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from sa_moe.sequence import tokens as tk
from sa_moe.sequence.layout import Segment, TimeBlockLayout
from sa_moe.sequence.tokens import SpecialTokenIds


class ActionTokenizerLike(Protocol):
    """FAST-style decoder: ids -> normalised actions [time_horizon, action_dim]."""

    def decode(self, ids: Sequence[int], time_horizon: int, action_dim: int) -> np.ndarray:
        """Decode one chunk."""


class ActionIdMapLike(Protocol):
    """Where FAST ids sit in the action expert's vocabulary (``FastVocabMapping`` has this)."""

    first_id: int

    @property
    def last_id(self) -> int:
        """Highest expert id of the block."""

    def to_fast(self, expert_ids: Any) -> Any:
        """Expert ids -> FAST ids."""


@dataclass
class BlockParse:
    """What one block's generated ids mean.

    text_ids: the text ids (no markers); is_silence: the block said nothing; answer_ended: the
    text was followed by ``<|silence|>`` (the answer's last chunk). action_ids: action ids in the
    expert vocabulary (ids outside the FAST range removed); fast_ids: the same as FAST ids;
    actions: decoded normalised actions [T, D] or None. problems: human-readable notes on what
    was malformed (empty when the output was clean).
    """

    text_ids: tuple[int, ...] = ()
    is_silence: bool = True
    answer_ended: bool = False
    action_ids: tuple[int, ...] = ()
    fast_ids: tuple[int, ...] | None = None
    actions: np.ndarray | None = None
    problems: list[str] = field(default_factory=list)
    block: int | None = None

    @property
    def ok(self) -> bool:
        """True when nothing was malformed."""
        return not self.problems


class BlockParser:
    """Parses the text and action segments of generated blocks for one layout.

    action_tokenizer: decodes FAST ids (``FastActionTokenizer``); action_map: expert ids <->
    FAST ids (``FastVocabMapping``); without them, action ids are checked against nothing and
    not decoded. action_dim: columns of a decoded chunk (7 for LIBERO/CALVIN); the chunk length
    is the action segment's frame budget.
    """

    def __init__(
        self,
        layout: TimeBlockLayout,
        token_ids: SpecialTokenIds,
        *,
        action_tokenizer: ActionTokenizerLike | None = None,
        action_map: ActionIdMapLike | None = None,
        action_dim: int = 7,
        text_segment: str | None = None,
        action_segment: str | None = None,
    ) -> None:
        self.layout = layout
        self.token_ids = token_ids
        self.text = self._pick(text_segment, "text")
        self.action = self._pick(action_segment, "action")
        if action_tokenizer is not None and action_map is None:
            raise ValueError(
                "BlockParser: an action_tokenizer needs action_map (expert ids -> FAST ids), "
                "e.g. FastVocabMapping.last_id_minus(pad_id - 1, tokenizer.vocab_size)"
            )
        self.action_tokenizer = action_tokenizer
        self.action_map = action_map
        self.action_dim = int(action_dim)

    def _pick(self, name: str | None, modality: str) -> Segment | None:
        if name is not None:
            return self.layout.segment(name)
        for seg in self.layout.output_segments:
            if seg.modality == modality:
                return seg
        return None

    # -- public -------------------------------------------------------------------------------
    def parse(
        self,
        text_ids: Sequence[int] | None,
        action_ids: Sequence[int] | None = None,
        *,
        block: int | None = None,
    ) -> BlockParse:
        """Parse one block. Either list may start with its (forced) start token; None = absent."""
        out = BlockParse(block=block)
        try:
            if text_ids is not None:
                self._parse_text([int(i) for i in text_ids], out)
            if action_ids is not None:
                self._parse_action([int(i) for i in action_ids], out)
        except Exception as exc:  # noqa: BLE001 - never raise inside a streaming session
            out.problems.append(f"parser error: {type(exc).__name__}: {exc}")
        return out

    # -- text ---------------------------------------------------------------------------------
    def _parse_text(self, ids: list[int], out: BlockParse) -> None:
        seg = self.text
        if seg is None:
            out.problems.append("text: the layout has no text output segment; text ids ignored")
            return
        start, end = self._id(seg, seg.start_token), self._id(seg, seg.end_token)
        silence = self._id(seg, tk.SILENCE)
        body, closed, trailing = _split(ids, start, end)
        if not closed:
            out.problems.append(f"text: missing {seg.end_token} after {len(body)} id(s)")
        if trailing:
            out.problems.append(f"text: {trailing} id(s) after {seg.end_token} ignored")
        text: list[int] = []
        saw_silence = False
        after_silence = 0
        for i in body:
            if i == silence:
                if saw_silence:
                    out.problems.append(f"text: repeated {tk.SILENCE}")
                saw_silence = True
                continue
            special = self.token_ids.token(seg.expert, i)
            if special is not None:
                out.problems.append(f"text: unexpected special token {special} dropped")
                continue
            if saw_silence:
                after_silence += 1
                continue
            text.append(i)
        if after_silence:
            out.problems.append(f"text: {after_silence} id(s) after {tk.SILENCE} ignored")
        if not text and not saw_silence:
            out.problems.append(
                f"text: empty segment (neither ids nor {tk.SILENCE}); read as silence"
            )
        if seg.budget is not None and len(text) + saw_silence > seg.budget:
            out.problems.append(
                f"text: {len(text) + saw_silence} tokens exceed the budget of {seg.budget}"
            )
        out.text_ids = tuple(text)
        out.is_silence = not text
        out.answer_ended = bool(text) and saw_silence

    # -- action -------------------------------------------------------------------------------
    def _parse_action(self, ids: list[int], out: BlockParse) -> None:
        seg = self.action
        if seg is None:
            out.problems.append("action: the layout has no action output segment; ids ignored")
            return
        start, end = self._id(seg, seg.start_token), self._id(seg, seg.end_token)
        body, closed, trailing = _split(ids, start, end)
        if not closed:
            out.problems.append(f"action: missing {seg.end_token} after {len(body)} id(s)")
        if trailing:
            out.problems.append(f"action: {trailing} id(s) after {seg.end_token} ignored")
        amap = self.action_map
        if amap is not None:
            lo, hi = int(amap.first_id), int(amap.last_id)
            bad = [i for i in body if not lo <= i <= hi]
            for i in bad[:3]:
                out.problems.append(f"action: id {i} outside FAST range [{lo}, {hi}] dropped")
            if len(bad) > 3:
                out.problems.append(
                    f"action: {len(bad) - 3} more id(s) outside the FAST range dropped"
                )
            body = [i for i in body if lo <= i <= hi]
        out.action_ids = tuple(body)
        if amap is None:
            return
        out.fast_ids = tuple(
            int(i) for i in np.asarray(amap.to_fast(np.asarray(body, dtype=np.int64))).reshape(-1)
        )
        if self.action_tokenizer is None:
            return
        if not body:
            out.problems.append("action: no FAST ids to decode")
            return
        T = seg.budget
        if T is None:
            out.problems.append(f"action: segment {seg.name!r} has no frame budget to decode into")
            return
        tok = self.action_tokenizer
        try:
            if hasattr(tok, "try_decode"):  # FastActionTokenizer: say why a chunk was repaired
                res = tok.try_decode(list(out.fast_ids), T, self.action_dim, strict=True)
                actions = res.actions
                if actions is None:
                    out.problems.append(
                        f"action: malformed FAST ids ({res.reason}); decoded leniently"
                    )
                    actions = tok.decode(list(out.fast_ids), T, self.action_dim)
            else:
                actions = tok.decode(list(out.fast_ids), time_horizon=T, action_dim=self.action_dim)
        except Exception as exc:  # noqa: BLE001 - a bad chunk must not end the session
            out.problems.append(f"action: decode failed: {type(exc).__name__}: {exc}")
            return
        if actions is None:
            out.problems.append("action: decoder returned no actions")
            return
        actions = np.asarray(actions)
        if actions.shape != (T, self.action_dim):
            out.problems.append(
                f"action: decoded shape {actions.shape}, expected ({T}, {self.action_dim})"
            )
        out.actions = actions

    def _id(self, seg: Segment, token: str) -> int:
        return self.token_ids.id(seg.expert, token)


def _split(ids: list[int], start: int, end: int) -> tuple[list[int], bool, int]:
    """Strip one leading start token; return (ids before the end token, closed, ids after it)."""
    if ids and ids[0] == start:
        ids = ids[1:]
    if end in ids:
        k = ids.index(end)
        return ids[:k], True, len(ids) - k - 1
    return ids, False, 0
