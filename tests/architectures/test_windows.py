"""Sliding windows per expert and per layer: a key is visible to expert e's query at layer l when
it lies within e's window at l (``q - p < window``, HF's rule), in full forwards and through the
unified cache; mixed windowed and full experts in one model."""

from __future__ import annotations

import pytest
import torch

from sa_moe.model import SAMoE

from .reference import every_expert_reference
from .test_families import ellsa_route

ATOL = 1e-5
#: family -> config overrides that turn windows on (every layer, or the layers layer_types names)
WINDOWED = {
    "mistral": dict(sliding_window=4),
    "qwen2": dict(use_sliding_window=True, sliding_window=3, max_window_layers=1),
    "starcoder2": dict(sliding_window=5),
    "phi3": dict(sliding_window=4),
    "smollm3": dict(use_sliding_window=True, sliding_window=3),
}


@pytest.mark.parametrize("family", list(WINDOWED))
def test_windowed_expert_equals_hf(checkpoints, family):
    ex = checkpoints.expert(family, **WINDOWED[family])
    assert any(s.window for s in ex.architecture.layers)
    model = SAMoE([checkpoints.expert("llama"), ex])
    B, T = 2, 19
    ids = torch.randint(0, 80, (B, T))
    mask = torch.ones(B, T, dtype=torch.long)
    mask[1, :5] = 0
    pos = (mask.cumsum(1) - 1).clamp(min=0)
    with torch.no_grad():
        ref = ex.hf_model(input_ids=ids, attention_mask=mask, position_ids=pos).logits
        got = model(ids, torch.ones_like(ids), position_ids=pos, attention_mask=mask).logits[1]
    real = mask.bool()
    torch.testing.assert_close(got.view(B, T, -1)[real], ref[real], atol=ATOL, rtol=0)
    # the window matters at this length: the same weights without it give other logits
    full = checkpoints.expert(family)
    with torch.no_grad():
        unwindowed = SAMoE([full])(
            ids, torch.zeros_like(ids), position_ids=pos, attention_mask=mask
        )
    assert (unwindowed.logits[0].view(B, T, -1)[real] - ref[real]).abs().max() > 1e-3


@pytest.mark.parametrize("steps", [(7, 1, 1, 1, 5, 4), (12, 8)])
def test_mixed_windowed_and_full_experts_with_the_cache(checkpoints, steps):
    """Llama (full) + Mistral (window 4 on every layer) + Gemma2 (window 5 on layer 0 only,
    soft-capped): full forward and prefill + incremental equal the HF-driven reference."""
    fams = ["llama", "mistral", "gemma2"]
    exs = [checkpoints.expert(f, **({"sliding_window": 4} if f == "mistral" else {})) for f in fams]
    model = SAMoE(exs)
    T = sum(steps)
    row = torch.tensor(([0] * 3 + [1] * 5 + [2] * 4 + [1] * 2 + [0] * 2 + [2] * 3) * 2)[:T]
    route = row[None]
    ids = torch.randint(0, 80, (1, T))
    hf = [
        checkpoints.hf_eager(f, **({"sliding_window": 4} if f == "mistral" else {})) for f in fams
    ]
    ref = every_expert_reference(hf, ids, route)
    cache = model.new_cache(1)
    outs, start = [], 0
    with torch.no_grad():
        full = model(ids, route)
        for n in steps:
            outs.append(model(ids[:, start : start + n], route[:, start : start + n], cache=cache))
            start += n
    for e in range(3):
        torch.testing.assert_close(full.logits[e], ref[e], atol=ATOL, rtol=0)
        got = torch.cat([o.logits[e] for o in outs])
        torch.testing.assert_close(got, ref[e], atol=ATOL, rtol=0)
    assert model.evict_out_of_window(cache) == 0  # a full-attention expert sees every row


def test_out_of_window_rows_are_dropped_and_outputs_do_not_change(checkpoints):
    """An all-windowed model (Mistral window 4 + Starcoder2 window 5) keeps, between steps, the
    widest window minus one rows (the next query is the window's last row), and still equals
    its full forward."""
    exs = [
        checkpoints.expert("mistral", sliding_window=4),
        checkpoints.expert("starcoder2", sliding_window=5),
    ]
    model = SAMoE(exs)
    T = 30
    route = ellsa_route(1, T)
    ids = torch.randint(0, 80, (1, T))
    cache = model.new_cache(1)
    outs, removed = [], 0
    with torch.no_grad():
        full = model(ids, route)
        outs.append(model(ids[:, :8], route[:, :8], cache=cache))
        removed += model.evict_out_of_window(cache)
        for t in range(8, T):
            outs.append(model(ids[:, t : t + 1], route[:, t : t + 1], cache=cache))
            removed += model.evict_out_of_window(cache)
            assert len(cache) <= 4  # positions next_position - 4 .. next_position - 1
    assert removed == T - 4 and cache.meta.position[0].tolist() == list(range(T - 4, T))
    for e in range(2):
        got = torch.cat([o.logits[e] for o in outs])
        torch.testing.assert_close(got, full.logits[e], atol=ATOL, rtol=0)
