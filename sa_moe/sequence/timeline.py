"""What happened in one interaction, block by block, as ids and embeddings (no tokenizers needed).

An ``EpisodeTimeline`` is the builder's input: per block, ``{segment name: content}`` for any
segment of the layout, whatever its modality. Content is a list of ids in the vocabulary of the
segment's expert (which may name the segment's markers as strings, e.g. ``"<|silence|>"``),
precomputed embeddings ``[n, hidden]``, or an int placeholder count of embeddings an encoder will
supply later. A segment absent from a block holds its fill (``<boi><eoi>``, ``<|silence|>``, the
dummy action). Answer labels follow the authors' labelling (``text_blocks``): ``<|silence|>``
while the user speaks; once the answer starts it is cut into chunks of the segment's budget (8 ids
per 1 s block), and the answer's last chunk ends with ``<|silence|>``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from sa_moe.sequence import tokens as tk

#: one segment's content in one block: ids (markers as their names), embeddings [n, hidden], or a
#: placeholder count of embeddings
Content = Sequence[int | str] | torch.Tensor | int


@dataclass
class BlockEvents:
    """One block of a timeline.

    content: segment name -> content (see the module docstring); a missing segment holds its fill.
    flags: free-form labels of the block (``"user_speaking"``, ``"barge_in"``, ...).
    """

    content: dict[str, Content] = field(default_factory=dict)
    flags: frozenset[str] = frozenset()

    def __post_init__(self) -> None:
        self.flags = frozenset(self.flags)
        clean: dict[str, Content] = {}
        for name, value in dict(self.content).items():
            if value is None:
                continue
            if isinstance(value, torch.Tensor):
                if value.ndim != 2:
                    raise ValueError(
                        f"BlockEvents[{name!r}]: embeddings must be [n, hidden], got shape "
                        f"{tuple(value.shape)}"
                    )
            elif isinstance(value, bool):
                raise ValueError(f"BlockEvents[{name!r}]: content is a bool ({value})")
            elif isinstance(value, int):
                if value < 0:
                    raise ValueError(
                        f"BlockEvents[{name!r}]: placeholder count must be >= 0, got {value}"
                    )
            else:
                value = tuple(v if isinstance(v, str) else int(v) for v in value)
            clean[name] = value
        self.content = clean


@dataclass
class EpisodeTimeline:
    """One interaction: the blocks, an optional system prompt (text ids) and free metadata."""

    blocks: list[BlockEvents]
    prompt_ids: Sequence[int] | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.blocks = list(self.blocks)
        if self.prompt_ids is not None:
            self.prompt_ids = tuple(int(i) for i in self.prompt_ids)

    @property
    def num_blocks(self) -> int:
        """Number of blocks."""
        return len(self.blocks)

    @classmethod
    def from_parts(
        cls,
        num_blocks: int,
        *,
        content: Mapping[str, Sequence[Content | None] | Content] | None = None,
        answers: Sequence[tuple[Sequence[int], int]] = (),
        answer_segment: str = "text_out",
        text_budget: int = 8,
        flags: Mapping[str, Sequence[int]] | None = None,
        prompt_ids: Sequence[int] | None = None,
        meta: Mapping[str, Any] | None = None,
    ) -> EpisodeTimeline:
        """Assemble a timeline from per-segment parts.

        content: segment name -> one entry per block (None = the fill), or one value for every
            block (a tensor or an int count, e.g. ``{"speech_in": 5}``).
        answers: ``(answer_ids, start_block)`` pairs for ``answer_segment``; its per-block labels
            come from ``text_blocks`` (chunks of ``text_budget`` ids, ``<|silence|>`` elsewhere).
        flags: flag name -> the blocks that carry it (``{"user_speaking": range(0, 3)}``).
        """
        if num_blocks < 1:
            raise ValueError(
                f"EpisodeTimeline.from_parts: num_blocks must be >= 1, got {num_blocks}"
            )
        per_segment: dict[str, list[Any]] = {}
        for name, value in (content or {}).items():
            if value is None or isinstance(value, torch.Tensor | int):
                per_segment[name] = [value] * num_blocks
            else:
                per_segment[name] = list(value)
                _check_len(f"content[{name!r}]", per_segment[name], num_blocks)
        if answer_segment in per_segment:
            raise ValueError(
                f"EpisodeTimeline.from_parts: {answer_segment!r} is given both as content and "
                "through answers; use one"
            )
        text = text_blocks(answers, num_blocks, text_budget)
        block_flags: list[set[str]] = [set() for _ in range(num_blocks)]
        for name, where in (flags or {}).items():
            for b in where:
                if not 0 <= b < num_blocks:
                    raise ValueError(f"flag {name!r} names block {b}, outside 0..{num_blocks - 1}")
                block_flags[b].add(name)
        blocks = []
        for b in range(num_blocks):
            c = {n: v[b] for n, v in per_segment.items() if v[b] is not None}
            if answers:
                c[answer_segment] = text[b]
            blocks.append(BlockEvents(c, flags=frozenset(block_flags[b])))
        return cls(blocks, prompt_ids=prompt_ids, meta=dict(meta or {}))


def text_blocks(
    answers: Sequence[tuple[Sequence[int], int]], num_blocks: int, budget: int = 8
) -> list[tuple[int | str, ...]]:
    """Per-block text targets in the authors' labelling: ids, then ``"<|silence|>"`` if it ends.

    Each answer ``(ids, start_block)`` is followed by ``<|silence|>`` and the result is cut into
    chunks of ``budget`` tokens placed in consecutive blocks from ``start_block`` on (so the
    marker counts against the budget: an answer of 8k ids ends with a block that is just
    ``<|silence|>``). ``start_block`` is typically the first block after the one in which the
    user's speech ends. Every other block is ``("<|silence|>",)``. Answers may not overlap and
    must fit in ``num_blocks``.
    """
    if budget < 1:
        raise ValueError(f"text_blocks: budget must be >= 1 token per block, got {budget}")
    out: list[tuple[int | str, ...]] = [(tk.SILENCE,) for _ in range(num_blocks)]
    owner: list[int | None] = [None] * num_blocks
    for a, (ids, start) in enumerate(answers):
        seq: tuple[int | str, ...] = (*(int(i) for i in ids), tk.SILENCE)
        n_chunks = (len(seq) + budget - 1) // budget
        if start < 0 or start + n_chunks > num_blocks:
            raise ValueError(
                f"text_blocks: answer {a} ({len(seq) - 1} ids, {n_chunks} blocks of {budget}) "
                f"starting at block {start} does not fit in {num_blocks} blocks; add blocks or "
                "start earlier"
            )
        for c in range(n_chunks):
            b = start + c
            if owner[b] is not None:
                raise ValueError(
                    f"text_blocks: answers {owner[b]} and {a} both claim block {b}; answers may "
                    "not overlap"
                )
            owner[b] = a
            out[b] = seq[c * budget : (c + 1) * budget]
    return out


def _check_len(what: str, seq: Sequence[Any], n: int) -> None:
    if len(seq) != n:
        raise ValueError(
            f"EpisodeTimeline.from_parts: {what} has {len(seq)} entries for {n} blocks"
        )
