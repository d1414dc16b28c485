"""The text modality: the model's words (output) and the system prompt's ids.

Pipeline: BPE ``encode``/``decode`` through the shared text tokenizer (its ids are the text-side
experts' ids 0..n-1). In ``prepare`` the tokenizer is given to every text-side expert that has none
of its own (tiny experts built from a config), so the layout's special tokens get one id in both.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from sa_moe.modality import BindContext, Decoded, Modality, ModalityError, Pipeline, Step
from sa_moe.modality.base import ANSWERS, Frozen, StreamSource, fingerprint
from sa_moe.sequence import tokens as tk
from sa_moe.sequence.layout import SYSTEM_PROMPTS, Segment
from sa_moe.sequence.modality import TEXT


class TextModality(Modality):
    """Text out: generation restricted to the tokenizer's ordinary ids and ``<|silence|>``.

    tokenizer: ``TextTokenizer`` (``encode(str)``, ``decode(ids)``, ``.hf``).
    prompts: system prompt per task (default: the released ones).
    """

    spec = TEXT

    def __init__(self, tokenizer: Any, prompts: dict[str, str] | None = None) -> None:
        if tokenizer is None:
            raise ModalityError("text modality: no tokenizer; set modalities.text.tokenizer")
        self.tokenizer = tokenizer
        self.prompts = dict(SYSTEM_PROMPTS if prompts is None else prompts)
        self._allowed: dict[str, torch.Tensor] = {}

    # ---- binding ------------------------------------------------------------------------------
    def prepare(self, ctx: BindContext) -> None:
        hf = getattr(self.tokenizer, "hf", self.tokenizer)
        added = set(getattr(hf, "added_tokens_decoder", {}) or {})
        ordinary = [i for i in range(int(self.tokenizer.vocab_size)) if i not in added]
        self._runs = _runs(ordinary)  # the text ids: every id that is not a special token
        experts = {s.expert for s in ctx.segments} | (
            {ctx.layout.prompt.expert} if ctx.layout.prompt is not None else set()
        )
        for name in sorted(experts):
            expert = ctx.experts[name]
            if expert.tokenizer is not None:
                continue
            if len(hf) > expert.vocab_size:
                raise ModalityError(
                    f"the text tokenizer has {len(hf)} ids but expert {name!r} only "
                    f"{expert.vocab_size}; raise its vocab_size in the size config"
                )
            expert.tokenizer = hf

    def bind(self, ctx: BindContext) -> None:
        super().bind(ctx)
        if ctx.token_ids is None:
            raise ModalityError("text modality: bind() needs the layout's special token ids")
        ordinary = [i for lo, hi in self._runs for i in range(lo, hi + 1)]
        self._ordinary = frozenset(ordinary)
        for seg in ctx.segments:
            # ordinary text ids only: no special token of any kind (the tokenizer's own, e.g.
            # <|endoftext|>, or another segment's boundary tokens), plus the segment's <|silence|>
            ids = [*ordinary, ctx.token_ids.id(seg.expert, tk.SILENCE)]
            self._allowed[seg.name] = torch.tensor(sorted(ids))

    def id_ranges(self) -> dict[str, list[tuple[int, int, str]]]:
        out: dict[str, list[tuple[int, int, str]]] = {}
        for seg in self.ctx.segments:
            out.setdefault(seg.expert, []).extend((lo, hi, "text") for lo, hi in self._runs)
        return out

    @property
    def pipeline(self) -> Pipeline:
        return Pipeline(
            (
                Step(
                    "bpe",
                    self.tokenizer.encode,
                    lambda ids: self.tokenizer.decode(list(ids)),
                    f"{type(self.tokenizer).__name__}, {self.tokenizer.vocab_size} ids",
                ),
            )
        )

    def _token_name(self, i: int) -> str:
        hf = getattr(self.tokenizer, "hf", None)
        try:
            return str(hf.convert_ids_to_tokens(int(i))) if hf is not None else f"id {i}"
        except Exception:  # noqa: BLE001 - an id outside the tokenizer
            return f"id {i}"

    # ---- prompt -------------------------------------------------------------------------------
    def prompt_ids(self, task: str) -> list[int]:
        """Token ids of the system prompt for ``task`` (``default``, ``asr``, ``qa``, ``vqa``)."""
        if task not in self.prompts:
            raise ModalityError(
                f"no system prompt for task {task!r}; known: {sorted(self.prompts)}"
            )
        return list(self.tokenizer.encode(self.prompts[task]))

    # ---- training targets -----------------------------------------------------------------
    def text_ids(self, text: str) -> list[int]:
        """An answer's text -> the text experts' ids (BPE, no special token added or allowed)."""
        ids = [int(i) for i in self.tokenizer.encode(text)]
        ordinary = getattr(self, "_ordinary", None)
        bad = [i for i in ids if ordinary is not None and i not in ordinary]
        if bad:
            raise ModalityError(
                f"text {text!r} tokenises to special token {self._token_name(bad[0])} (id "
                f"{bad[0]}); an answer is plain text: remove the token from the text"
            )
        return ids

    def target_source(self, segment: Segment) -> StreamSource | None:
        """The episode's timed answers (``ANSWERS``)."""
        return StreamSource(ANSWERS)

    def target(self, segment: Segment, raw: Any) -> list[int | str]:
        """An answer's text -> its ids (``text_ids``); the loader cuts them per block."""
        return list(self.text_ids(str(raw)))

    def cache_fingerprint(self, segment: Segment) -> dict[str, str]:
        hf = getattr(self.tokenizer, "hf", None)
        backend = getattr(hf, "backend_tokenizer", None)
        state = backend.to_str() if backend is not None else repr(self.tokenizer)
        return {"text_tokenizer": fingerprint(type(self.tokenizer).__name__, state)}

    def frozen(self, segment: Segment, raws: Sequence[Any]) -> list[Frozen] | None:
        """Answer texts -> ``{"ids": int64 [n]}`` each."""
        return [{"ids": np.asarray(self.text_ids(str(r)), dtype=np.int64)} for r in raws]

    def from_frozen(self, segment: Segment, parts: Frozen, *, block: int) -> list[int]:
        return [int(i) for i in parts["ids"]]

    # ---- output -------------------------------------------------------------------------------
    def allowed_ids(self, segment: Segment) -> torch.Tensor | None:
        return self._allowed[segment.name]

    def stop_markers(self, segment: Segment) -> tuple[str, ...]:
        return (tk.SILENCE,)

    def decode(self, segment: Segment, ids: Sequence[int]) -> Decoded:
        """Content ids (markers included) -> the words said; ``ended`` when ``<|silence|>``
        follows words (the answer's last chunk)."""
        table = self.ctx.token_ids
        assert table is not None
        silence = table.id(segment.expert, tk.SILENCE)
        out = Decoded(list(int(i) for i in ids))
        words: list[int] = []
        saw_silence, after = False, 0
        for i in out.ids:
            if i == silence:
                if saw_silence:
                    out.problems.append(f"text: repeated {tk.SILENCE}")
                saw_silence = True
                continue
            if i not in self._ordinary:
                special = table.token(segment.expert, i) or self._token_name(i)
                out.problems.append(f"text: unexpected special token {special} dropped")
                continue
            if saw_silence:
                after += 1
                continue
            words.append(i)
        if after:
            out.problems.append(f"text: {after} id(s) after {tk.SILENCE} ignored")
        if not words and not saw_silence:
            out.problems.append(
                f"text: empty segment (neither ids nor {tk.SILENCE}); read as silence"
            )
        if segment.budget is not None and len(words) + saw_silence > segment.budget:
            out.problems.append(
                f"text: {len(words) + saw_silence} tokens exceed the budget of {segment.budget}"
            )
        try:
            out.words = self.tokenizer.decode(words).strip() if words else ""
        except Exception as exc:  # noqa: BLE001 - never raise inside a streaming session
            out.problems.append(f"text: decode failed: {type(exc).__name__}: {exc}")
        out.value = words
        out.is_fill = not words
        out.ended = bool(words) and saw_silence
        return out


def _runs(ids: list[int]) -> list[tuple[int, int]]:
    """Sorted ids -> contiguous ``(first, last)`` runs."""
    runs: list[tuple[int, int]] = []
    for i in ids:
        if runs and runs[-1][1] == i - 1:
            runs[-1] = (runs[-1][0], i)
        else:
            runs.append((i, i))
    return runs
