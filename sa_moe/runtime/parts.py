"""What a duplex session needs besides the model: layout, token ids and the modality codecs."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from sa_moe.model import SAMoE
from sa_moe.sequence import SYSTEM_PROMPTS, SpecialTokenIds, TimeBlockLayout
from sa_moe.sequence import tokens as tk


class RuntimeSetupError(ValueError):
    """A session cannot be set up from the given parts (names the missing part and the fix)."""


@dataclass
class DuplexParts:
    """Everything ``DuplexSession`` uses.

    speech: the speech front end (``sa_moe.experts.speech.SpeechExpert``): stateful
        ``block_embeddings(audio [S] | [B, S]) -> [n, hidden] | [B, n, hidden]``, ``reset(B)``,
        ``utterance_embeddings(audio)``.
    text_tokenizer: ``encode(str) -> list[int]`` / ``decode(ids) -> str`` for the text expert.
    image_tokenizer / image_map: ``encode(uint8 [B, H, W, 3]) -> ids [B, h, w]`` and codebook id ->
        expert id (``ImageVocabMapping``); without them image segments stay empty (``<boi><eoi>``).
    action_tokenizer / action_map: FAST tokenizer (with its normaliser) and FAST id <-> expert id
        (``FastVocabMapping``); without them action decoding is unconstrained and nothing is decoded.
    prompts: system prompt text per task (``SYSTEM_PROMPTS``).
    """

    model: SAMoE
    layout: TimeBlockLayout
    token_ids: SpecialTokenIds
    speech: Any
    text_tokenizer: Any
    image_tokenizer: Any = None
    image_map: Any = None
    action_tokenizer: Any = None
    action_map: Any = None
    action_dim: int = 7
    prompts: dict[str, str] = field(default_factory=lambda: dict(SYSTEM_PROMPTS))

    # ---- derived ids ------------------------------------------------------------------------
    def segment_expert(self, segment: str) -> int:
        """Route id of a segment's expert."""
        return self.layout.expert_index(self.layout.segment(segment).expert)

    def special(self, segment: str, token: str) -> int:
        """Id of a special token in the vocabulary of ``segment``'s expert."""
        return self.token_ids.id(self.layout.segment(segment).expert, token)

    def text_allowed_ids(self, segment: str) -> torch.Tensor:
        """Ids the text decoder may emit: the text tokenizer's ordinary ids and ``<|silence|>``
        (``<|text_end|>`` is the stop id)."""
        vocab = self.text_tokenizer.vocab_size
        specials = set(self.token_ids.ids(self.layout.segment(segment).expert).values())
        ids = [i for i in range(vocab) if i not in specials]
        ids.append(self.special(segment, tk.SILENCE))
        return torch.tensor(sorted(ids))

    def action_allowed_ids(self) -> torch.Tensor | None:
        """FAST ids in the action expert's vocabulary (None when no FAST mapping is set)."""
        if self.action_map is None:
            return None
        return torch.as_tensor(np.asarray(self.action_map.allowed_ids), dtype=torch.long)

    def prompt_ids(self, task: str) -> list[int]:
        """Token ids of the system prompt for ``task`` (``default``, ``asr``, ``qa``, ``vqa``)."""
        if task not in self.prompts:
            raise RuntimeSetupError(
                f"no system prompt for task {task!r}; known: {sorted(self.prompts)}"
            )
        return list(self.text_tokenizer.encode(self.prompts[task]))


def parts_from_system(system: Any) -> DuplexParts:
    """Collect ``DuplexParts`` from what ``sa_moe.build.build`` returned.

    The id mappings come from the config's ``vocab`` node: ``image_offset`` (expert id of
    codebook id 0; null = find Emu3's visual tokens in the vision expert's tokenizer) and
    ``fast_last_id`` (FAST id f -> ``fast_last_id - f``; null = the action expert's pad id - 1,
    as ELLSA does).
    """
    from sa_moe.plugins.action import FastVocabMapping
    from sa_moe.plugins.vision.base import ImageVocabMapping

    missing = [k for k in ("model", "layout", "special_token_ids") if getattr(system, k) is None]
    if missing:
        raise RuntimeSetupError(
            f"the built system has no {', '.join(missing)}; build the whole experiment "
            "(sa_moe.build.build(cfg) without parts=...)"
        )
    speech = system.encoders.get("speech_frontend")
    if speech is None:
        raise RuntimeSetupError(
            "the experiment has no speech front end (encoders.speech_frontend); a duplex "
            "session listens through it: add `/encoder@encoders.speech_frontend: speech_frontend`"
        )
    tok = system.tokenizers
    text = tok.get("text")
    if text is None:
        raise RuntimeSetupError("the experiment has no text tokenizer (tokenizers.text)")
    vocab = dict(system.cfg.get("vocab") or {})
    layout = system.layout
    image, image_map = tok.get("image"), None
    img_seg = next((s for s in layout.segments if s.modality == "image"), None)
    if image is not None and img_seg is not None:
        expert = system.experts[img_seg.expert]
        offset = vocab.get("image_offset")
        if offset is None:
            if expert.tokenizer is None:
                raise RuntimeSetupError(
                    "vocab.image_offset is null but the vision expert has no tokenizer to find "
                    "Emu3's visual tokens in; set vocab.image_offset"
                )
            image_map = ImageVocabMapping.from_emu3_vocab(expert.tokenizer.get_vocab())
        else:
            image_map = ImageVocabMapping(int(offset), image.codebook_size, expert.vocab_size)
    fast, fast_map = tok.get("action"), None
    act_seg = next((s for s in layout.segments if s.modality == "action"), None)
    if fast is not None and act_seg is not None:
        expert = system.experts[act_seg.expert]
        last = vocab.get("fast_last_id")
        if last is None:
            pad = expert.config.pad_token_id
            if pad is None:
                raise RuntimeSetupError(
                    f"vocab.fast_last_id is null and expert {expert.name!r} has no pad_token_id; "
                    "set vocab.fast_last_id (FAST id f goes to fast_last_id - f)"
                )
            last = int(pad) - 1
        fast_map = FastVocabMapping.last_id_minus(
            int(last), fast.vocab_size, expert_vocab_size=expert.vocab_size
        )
    return DuplexParts(
        model=system.model,
        layout=layout,
        token_ids=system.special_token_ids,
        speech=speech,
        text_tokenizer=text,
        image_tokenizer=image if image_map is not None else None,
        image_map=image_map,
        action_tokenizer=fast if fast_map is not None else None,
        action_map=fast_map,
    )
