"""Greedy / sampled, constrained decoding of one expert over a UnifiedKVCache."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import torch

from .cache import UnifiedKVCache


@dataclass
class DecodeResult:
    """ids: [B, L] generated ids (-1 after an item stopped); lengths: [B] ids generated per item;
    stopped: [B] True where a stop id ended the item; hidden: [B, L, hidden_e] last-layer hidden
    states of the fed generated tokens (zeros where not fed: an item's last id is never fed)."""

    ids: torch.Tensor
    lengths: torch.Tensor
    stopped: torch.Tensor
    hidden: torch.Tensor

    def item(self, b: int) -> list[int]:
        """Generated ids of batch item b."""
        return self.ids[b, : int(self.lengths[b])].tolist()


def _allowed_mask(allowed: Iterable[int] | torch.Tensor | None, vocab: int, device) -> torch.Tensor:
    if allowed is None:
        return torch.ones(vocab, dtype=torch.bool, device=device)
    idx = torch.as_tensor(list(allowed) if not torch.is_tensor(allowed) else allowed)
    idx = idx.to(device=device, dtype=torch.long)
    if idx.numel() == 0 or idx.min() < 0 or idx.max() >= vocab:
        raise ValueError(
            f"allowed ids must be a non-empty set inside the expert vocabulary [0, {vocab})"
        )
    mask = torch.zeros(vocab, dtype=torch.bool, device=device)
    mask[idx] = True
    return mask


@torch.no_grad()
def decode(
    model: torch.nn.Module,
    cache: UnifiedKVCache,
    *,
    expert: int,
    logits: torch.Tensor,
    max_new_tokens: int,
    allowed_ids: Iterable[int] | torch.Tensor | None = None,
    stop_ids: Iterable[int] = (),
    active: torch.Tensor | None = None,
    temperature: float = 0.0,
    top_k: int | None = None,
    generator: torch.Generator | None = None,
    block: int | torch.Tensor = 0,
    segment: int = 0,
) -> DecodeResult:
    """Generate up to ``max_new_tokens`` ids of ``expert``, one token per step.

    logits: [B, vocab_e] logits of the last position already fed (e.g. of ``<bot>``). Every
    generated id except each item's last is fed back through ``model`` (appending to ``cache``
    with positions from ``cache.next_position``), so the caller feeds the last one itself (e.g.
    ``<eot>`` joined with a forced ``<boa>``). Only ids in ``allowed_ids`` (plus ``stop_ids``) can
    be chosen. ``active`` [B] marks items that decode at all; finished or inactive items are fed as
    padding (their cache rows are invalid). temperature 0 = greedy.
    """
    bsz, vocab = logits.shape
    dev = logits.device
    stops = torch.as_tensor(list(stop_ids), dtype=torch.long, device=dev)
    allow = _allowed_mask(allowed_ids, vocab, dev)
    if stops.numel():
        allow[stops] = True
    live = torch.ones(bsz, dtype=torch.bool, device=dev) if active is None else active.clone()
    ids = torch.full((bsz, max_new_tokens), -1, dtype=torch.long, device=dev)
    lengths = torch.zeros(bsz, dtype=torch.long, device=dev)
    stopped = torch.zeros(bsz, dtype=torch.bool, device=dev)
    hidden = None
    block_t = torch.as_tensor(block, device=dev).expand(bsz)[:, None]
    for step in range(max_new_tokens):
        if not bool(live.any()):
            break
        scores = logits.float().masked_fill(~allow, float("-inf"))
        if temperature > 0:
            scores = scores / temperature
            if top_k is not None:
                kth = scores.topk(min(top_k, vocab), dim=-1).values[:, -1:]
                scores = scores.masked_fill(scores < kth, float("-inf"))
            nxt = torch.multinomial(scores.softmax(-1), 1, generator=generator)[:, 0]
        else:
            nxt = scores.argmax(-1)
        ids[:, step] = torch.where(live, nxt, ids[:, step])
        lengths += live.long()
        hit = live & torch.isin(nxt, stops) if stops.numel() else torch.zeros_like(live)
        stopped |= hit
        live = live & ~hit
        if step == max_new_tokens - 1 or not bool(live.any()):
            break
        out = model(
            input_ids=torch.where(live, nxt, torch.zeros_like(nxt))[:, None],
            expert_ids=torch.full((bsz, 1), expert, dtype=torch.long, device=dev),
            attention_mask=live[:, None].long(),
            cache=cache,
            block_ids=block_t,
            segment_ids=torch.full((bsz, 1), segment, dtype=torch.long, device=dev),
        )
        logits = out.logits[expert]
        h = out.hidden_states[expert]
        if hidden is None:
            hidden = h.new_zeros(bsz, max_new_tokens, h.shape[-1])
        hidden[:, step] = torch.where(live[:, None], h, hidden[:, step])
    if hidden is None:
        width = model.experts[expert].hidden_size if hasattr(model, "experts") else 0
        hidden = logits.new_zeros(bsz, max_new_tokens, width)
    return DecodeResult(ids, lengths, stopped, hidden)
