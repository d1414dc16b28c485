"""Every first-party family against Hugging Face in fp32 (to 1e-5): alone, mixed with a Llama
expert (against the every-expert-on-every-token reference driven by the HF models' own forward),
and prefill + incremental steps through the unified cache. Every checkpoint has its norm
weights and biases moved off their init and non-trivial rope/multiplier settings (families.py)."""

from __future__ import annotations

import pytest
import torch

from sa_moe.model import SAMoE

from .families import FAMILIES
from .reference import every_expert_reference

ATOL = 1e-5
OTHERS = [f for f in FAMILIES if f != "llama"]


def ellsa_route(B: int, T: int) -> torch.Tensor:
    """Runs of 4 / 5 / 3 / 4 tokens alternating between expert 0 and 1, rolled per item."""
    pattern: list[int] = []
    while len(pattern) < T:
        for e, n in ((0, 4), (1, 5), (0, 3), (1, 4)):
            pattern += [e] * n
    r = torch.tensor(pattern[:T])
    return torch.stack([r.roll(3 * b) for b in range(B)])


@pytest.mark.parametrize("family", list(FAMILIES))
@pytest.mark.parametrize("padding", ["none", "left"])
def test_single_expert_equals_hf(checkpoints, family, padding):
    ex = checkpoints.expert(family)
    other = checkpoints.expert("llama" if family != "llama" else "mistral", name="other")
    model = SAMoE([other, ex])  # the expert under test is index 1: routing, not position 0
    B, T = 2, 23
    ids = torch.randint(0, 80, (B, T))
    mask = torch.ones(B, T, dtype=torch.long)
    if padding == "left":
        mask[1, :6] = 0
    pos = (mask.cumsum(1) - 1).clamp(min=0)
    with torch.no_grad():
        ref = ex.hf_model(input_ids=ids, attention_mask=mask, position_ids=pos).logits
        out = model(ids, torch.ones_like(ids), position_ids=pos, attention_mask=mask)
    got = out.logits[1].view(B, T, -1)
    real = mask.bool()
    torch.testing.assert_close(got[real], ref[real], atol=ATOL, rtol=0)
    assert torch.isfinite(got).all()  # padding rows stay finite


@pytest.mark.parametrize("family", OTHERS)
def test_mixed_with_llama_equals_every_expert_reference(checkpoints, family):
    exs = [checkpoints.expert("llama"), checkpoints.expert(family)]
    model = SAMoE(exs)
    B, T = 2, 23
    route = ellsa_route(B, T)
    ids = torch.randint(0, 80, (B, T))
    mask = torch.ones(B, T, dtype=torch.long)
    mask[1, :3] = 0
    pos = (mask.cumsum(1) - 1).clamp(min=0)
    with torch.no_grad():
        out = model(ids, route, position_ids=pos, attention_mask=mask)
    hf = [checkpoints.hf_eager("llama"), checkpoints.hf_eager(family)]
    ref = every_expert_reference(hf, ids, route, pos, mask)
    real = mask.bool()
    for e in range(2):
        keep = real[route == e]
        assert out.logits[e].shape[0] == int((route == e).sum())
        torch.testing.assert_close(out.logits[e][keep], ref[e][keep], atol=ATOL, rtol=0)


@pytest.mark.parametrize("family", OTHERS)
def test_prefill_then_incremental_equals_reference(checkpoints, family):
    exs = [checkpoints.expert("llama"), checkpoints.expert(family)]
    model = SAMoE(exs)
    T = 26
    route = ellsa_route(1, T)
    ids = torch.randint(0, 80, (1, T))
    cache = model.new_cache(1, capacity=4)  # small capacity: exercises growth
    outs = []
    with torch.no_grad():
        start = 0
        for n in (9, 1, 1, 4, 2, 9):  # prefill, single tokens, short blocks
            outs.append(model(ids[:, start : start + n], route[:, start : start + n], cache=cache))
            start += n
    assert start == T and len(cache) == T
    hf = [checkpoints.hf_eager("llama"), checkpoints.hf_eager(family)]
    ref = every_expert_reference(hf, ids, route)
    for e in range(2):
        got = torch.cat([o.logits[e] for o in outs])
        torch.testing.assert_close(got, ref[e], atol=ATOL, rtol=0)


def test_three_experts_with_different_scales_caps_and_ropes(checkpoints):
    """Granite's softmax scale (folded into q), Gemma2's soft-capped logits (eager fallback for
    the layer) and Phi-3's partial rotary in one sequence."""
    fams = ["granite", "gemma2", "phi3"]
    exs = [checkpoints.expert(f) for f in fams]
    model = SAMoE(exs)
    B, T = 2, 21
    row = torch.tensor(([0] * 4 + [1] * 5 + [2] * 3 + [0] * 2 + [2] * 4 + [1] * 3)[:T])
    route = torch.stack([row, row.roll(5)])
    ids = torch.randint(0, 80, (B, T))
    with torch.no_grad():
        out = model(ids, route)
    ref = every_expert_reference([checkpoints.hf_eager(f) for f in fams], ids, route)
    for e in range(3):
        assert int((route == e).sum()) > 0
        torch.testing.assert_close(out.logits[e], ref[e], atol=ATOL, rtol=0)


def test_loss_uses_the_family_logits(checkpoints):
    """SAMoE.loss without stored logits goes through the family's logits (Granite divides by
    logits_scaling, Gemma2 soft-caps), like the HF model's own loss."""
    for family in ("granite", "gemma2", "cohere"):
        ex = checkpoints.expert(family)
        model = SAMoE([ex])
        ids = torch.randint(0, 80, (1, 12))
        labels = ids.roll(-1, 1)
        labels[0, -1] = -100
        with torch.no_grad():
            full = model(ids, torch.zeros_like(ids), labels=labels).loss
            bare = model(ids, torch.zeros_like(ids), return_logits=False)
            lazy = model.loss(bare, labels)
            hf = ex.hf_model(input_ids=ids).logits[0, :-1]
        want = torch.nn.functional.cross_entropy(hf, ids[0, 1:])
        torch.testing.assert_close(full, want, atol=1e-5, rtol=0)
        torch.testing.assert_close(lazy, want, atol=1e-5, rtol=0)


def test_gradients_flow_through_every_family(checkpoints):
    """One backward through a mixed model with the soft-capped fallback and the folded scale:
    finite gradients on both experts' q/k/v, none on an expert without tokens."""
    exs = [checkpoints.expert(f) for f in ("gemma2", "granite", "olmo2")]
    model = SAMoE(exs)
    route = torch.tensor([[0, 0, 1, 1, 0, 1, 1, 0]])
    ids = torch.randint(0, 80, route.shape)
    out = model(ids, route, labels=ids.roll(-1, 1))
    out.loss.backward()
    for e, ex in enumerate(exs):
        grads = [p.grad for p in ex.parameters() if p.grad is not None]
        if e < 2:
            assert grads and all(torch.isfinite(g).all() for g in grads), ex.name
        else:
            assert all(g.abs().sum() == 0 for g in grads), ex.name
