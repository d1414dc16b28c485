import pytest
import torch

from sa_moe.sequence import PAPER_NAMES, SequenceBatch, SpecialTokenIds, TimeBlockLayout


class DictVocab:
    """A vocabulary without a tokenizer: ids 0..size-1 exist, special tokens are appended."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.tokens: dict[str, int] = {}

    def add_special_tokens(self, tokens: list[str]) -> dict[str, int]:
        for t in tokens:
            if t not in self.tokens:
                self.tokens[t] = self.size
                self.size += 1
        return {t: self.tokens[t] for t in tokens}


#: vocab sizes of the dict-backed experts (speech/text side small, action side with a FAST block)
SIZES = {"speech": 1000, "action": 2000, "vision": 1500, "text": 1200, "dense": 3000}


def attach_dict(layout: TimeBlockLayout) -> SpecialTokenIds:
    return layout.attach({e: DictVocab(SIZES[e]) for e in layout.experts})


def render(batch: SequenceBatch, table: SpecialTokenIds, item: int = 0) -> list[str]:
    """Rows of one item as 'X:token' (X = first letter of the expert, '@' = embedding slot)."""
    out = []
    for t in range(batch.length):
        if not batch.attention_mask[item, t]:
            continue
        expert = batch.experts[int(batch.expert_ids[item, t])]
        if batch.embed_mask[item, t]:
            out.append(f"{expert[0].upper()}:@")
            continue
        i = int(batch.input_ids[item, t])
        name = table.token(expert, i)
        out.append(f"{expert[0].upper()}:{PAPER_NAMES[name] if name else i}")
    return out


def render_labels(batch: SequenceBatch, table: SpecialTokenIds, item: int = 0) -> list[str]:
    out = []
    for t in range(batch.length):
        if not batch.attention_mask[item, t]:
            continue
        lab = int(batch.labels[item, t])
        if lab == -100:
            out.append("-")
            continue
        expert = batch.experts[int(batch.expert_ids[item, t])]
        name = table.token(expert, lab)
        out.append(PAPER_NAMES[name] if name else str(lab))
    return out


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


# ---- ELLSA-layout shorthands for the builder tests (segment names of the 1 s / 0.48 s presets)
def ev(speech=None, images=None, text_ids=(), silence=False, action_ids=None, extra=None, **kw):
    """BlockEvents for the presets' segments: speech_in, image_*, text_out, action_out."""
    from sa_moe.sequence import BlockEvents
    from sa_moe.sequence import tokens as tk

    content = {}
    if speech is not None:
        content["speech_in"] = speech
    content.update(images or {})
    text = [int(i) for i in text_ids]
    if silence or not text:
        text.append(tk.SILENCE)
    content["text_out"] = text
    if action_ids is not None:
        content["action_out"] = action_ids
    content.update(extra or {})
    return BlockEvents(content, **kw)


def from_parts(num_blocks, *, speech=None, images=None, actions=None, **kw):
    """EpisodeTimeline.from_parts with the presets' segment names."""
    from sa_moe.sequence import EpisodeTimeline

    content = dict(images or {})
    if speech is not None:
        content["speech_in"] = speech
    if actions is not None:
        content["action_out"] = actions
    return EpisodeTimeline.from_parts(num_blocks, content=content, **kw)
