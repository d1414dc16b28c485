"""What happened in one interaction, block by block, as ids and embeddings (no tokenizers needed).

An ``EpisodeTimeline`` is the builder's input: per block the speech input (encoder embeddings
[n, hidden] or just a count when the encoder runs later), the image token ids per camera
segment, the target text of the block, the target action ids, and flags. Text targets follow the
authors' labelling (``text_blocks``): ``<|silence|>`` while the user speaks; once the answer
starts it is cut into chunks of the text budget (8 ids per 1 s block), and the answer's last
chunk ends with ``<|silence|>``. All ids are already in the vocabulary of the expert that
processes the segment (action ids: FAST ids mapped into the action expert's vocabulary; image
ids: VQ codes plus the segment's ``id_offset``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

SpeechInput = torch.Tensor | int | None


@dataclass
class BlockEvents:
    """One block of a timeline.

    speech: encoder embeddings [n, hidden] (n <= the speech budget), or an int placeholder
        count of embeddings an encoder will supply later, or None (no speech segment content).
    images: segment name -> image token ids (e.g. ``{"image_front": [...], "image_wrist":
        [...]}``); a missing camera uses the segment's fill (``<boi><eoi>``).
    text_ids: target text ids of this block (the model's answer chunk), without markers.
    silence: append ``<|silence|>`` after ``text_ids``; a block with no text ids is always
        silent. ``text_ids`` + silence is the answer's last chunk.
    action_ids: target action ids (expert vocabulary), or None for the segment's fill (dummy).
    extra: segment name -> content for segments of other modalities (ids or embeddings).
    flags: free-form labels of the block (``"user_speaking"``, ``"barge_in"``, ...).
    """

    speech: SpeechInput = None
    images: dict[str, Sequence[int]] = field(default_factory=dict)
    text_ids: Sequence[int] = ()
    silence: bool = False
    action_ids: Sequence[int] | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    flags: frozenset[str] = frozenset()

    def __post_init__(self) -> None:
        self.text_ids = tuple(int(i) for i in self.text_ids)
        if not self.text_ids:
            self.silence = True
        if self.action_ids is not None:
            self.action_ids = tuple(int(i) for i in self.action_ids)
        self.images = {k: tuple(int(i) for i in v) for k, v in self.images.items()}
        self.flags = frozenset(self.flags)
        if isinstance(self.speech, torch.Tensor) and self.speech.ndim != 2:
            raise ValueError(
                f"BlockEvents.speech: embeddings must be [n, hidden], got shape "
                f"{tuple(self.speech.shape)}"
            )
        if isinstance(self.speech, int) and not isinstance(self.speech, bool) and self.speech < 0:
            raise ValueError(
                f"BlockEvents.speech: placeholder count must be >= 0, got {self.speech}"
            )

    @property
    def speech_count(self) -> int:
        """Number of speech embeddings (0 when there is no speech)."""
        if self.speech is None:
            return 0
        if isinstance(self.speech, torch.Tensor):
            return int(self.speech.shape[0])
        return int(self.speech)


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
        speech: Sequence[SpeechInput] | SpeechInput = None,
        images: Mapping[str, Sequence[Sequence[int] | None]] | None = None,
        answers: Sequence[tuple[Sequence[int], int]] = (),
        text_budget: int = 8,
        actions: Sequence[Sequence[int] | None] | None = None,
        flags: Mapping[str, Sequence[int]] | None = None,
        prompt_ids: Sequence[int] | None = None,
        meta: Mapping[str, Any] | None = None,
    ) -> EpisodeTimeline:
        """Assemble a timeline from per-block parts.

        speech: one entry per block, or a single value for every block (e.g. a count of 5).
        images: segment name -> one id list (or None) per block.
        answers: ``(answer_ids, start_block)`` pairs; text labels come from ``text_blocks``.
        actions: one action id list (or None = dummy fill) per block.
        flags: flag name -> the blocks that carry it (``{"user_speaking": range(0, 3)}``).
        """
        if num_blocks < 1:
            raise ValueError(
                f"EpisodeTimeline.from_parts: num_blocks must be >= 1, got {num_blocks}"
            )
        if speech is None or isinstance(speech, torch.Tensor | int):
            speech_list: list[SpeechInput] = [speech] * num_blocks
        else:
            speech_list = list(speech)
        _check_len("speech", speech_list, num_blocks)
        images = dict(images or {})
        for name, per_block in images.items():
            _check_len(f"images[{name!r}]", per_block, num_blocks)
        if actions is not None:
            _check_len("actions", actions, num_blocks)
        text = text_blocks(answers, num_blocks, text_budget)
        block_flags: list[set[str]] = [set() for _ in range(num_blocks)]
        for name, where in (flags or {}).items():
            for b in where:
                if not 0 <= b < num_blocks:
                    raise ValueError(f"flag {name!r} names block {b}, outside 0..{num_blocks - 1}")
                block_flags[b].add(name)
        blocks = []
        for b in range(num_blocks):
            ids, silent = text[b]
            blocks.append(
                BlockEvents(
                    speech=speech_list[b],
                    images={n: v[b] for n, v in images.items() if v[b] is not None},
                    text_ids=ids,
                    silence=silent,
                    action_ids=None if actions is None else actions[b],
                    flags=frozenset(block_flags[b]),
                )
            )
        return cls(blocks, prompt_ids=prompt_ids, meta=dict(meta or {}))


def text_blocks(
    answers: Sequence[tuple[Sequence[int], int]], num_blocks: int, budget: int = 8
) -> list[tuple[tuple[int, ...], bool]]:
    """Per-block text targets ``(text_ids, silence)`` in the authors' labelling.

    Each answer ``(ids, start_block)`` is followed by ``<|silence|>`` and the result is cut into
    chunks of ``budget`` tokens placed in consecutive blocks from ``start_block`` on (so the
    marker counts against the budget: an answer of 8k ids ends with a block that is just
    ``<|silence|>``). ``start_block`` is typically the first block after the one in which the
    user's speech ends. Every other block is ``<|silence|>``. Answers may not overlap and must
    fit in ``num_blocks``.
    """
    if budget < 1:
        raise ValueError(f"text_blocks: budget must be >= 1 token per block, got {budget}")
    out: list[tuple[tuple[int, ...], bool]] = [((), True) for _ in range(num_blocks)]
    owner: list[int | None] = [None] * num_blocks
    for a, (ids, start) in enumerate(answers):
        ids = tuple(int(i) for i in ids)
        n_chunks = len(ids) // budget + 1  # the +1 holds the trailing <|silence|>
        if start < 0 or start + n_chunks > num_blocks:
            raise ValueError(
                f"text_blocks: answer {a} ({len(ids)} ids, {n_chunks} blocks of {budget}) starting "
                f"at block {start} does not fit in {num_blocks} blocks; add blocks or start earlier"
            )
        for c in range(n_chunks):
            b = start + c
            if owner[b] is not None:
                raise ValueError(
                    f"text_blocks: answers {owner[b]} and {a} both claim block {b}; answers may "
                    "not overlap"
                )
            owner[b] = a
            chunk = ids[c * budget : (c + 1) * budget]
            out[b] = (chunk, c == n_chunks - 1)
    return out


def _check_len(what: str, seq: Sequence[Any], n: int) -> None:
    if len(seq) != n:
        raise ValueError(
            f"EpisodeTimeline.from_parts: {what} has {len(seq)} entries for {n} blocks"
        )
