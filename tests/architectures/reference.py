"""The authors' way, driven by the HF models' own forward (independent of sa_moe.model and of the
adapters): every expert runs on every token; at each layer, the K/V of each token are taken from
its routed expert; each expert's outputs are sliced at its own tokens.

HF's attention kernel is swapped for one that captures or substitutes K/V: for layer l, one
round of full forwards captures every expert's post-RoPE K/V at l (the layers before l already
use the mixed K/V), then the mixed K/V are fixed; a last round gives the logits. Everything but
the kernel (norms, residual forms, multipliers, RoPE per layer type, masks with sliding windows,
soft-caps, logit scaling) is the HF models' own code.
"""

from __future__ import annotations

import contextlib
import sys

import torch
from torch import nn


def _repeat(x: torch.Tensor, n: int) -> torch.Tensor:
    return x if n == 1 else x.repeat_interleave(n, 1)


@contextlib.contextmanager
def _kernel(models, fn):
    modules = {sys.modules[type(m.get_decoder().layers[0].self_attn).__module__] for m in models}
    saved = [(mod, mod.eager_attention_forward) for mod in modules]
    try:
        for mod, _ in saved:
            mod.eager_attention_forward = fn
        yield
    finally:
        for mod, old in saved:
            mod.eager_attention_forward = old


@torch.no_grad()
def every_expert_reference(models, input_ids, route, position_ids=None, attention_mask=None):
    """models: HF causal LMs loaded with ``attn_implementation="eager"``; input_ids, route,
    position_ids, attention_mask: [B, T]. Returns per-expert logits [N_e, V_e] (row-major)."""
    n_layers = models[0].config.num_hidden_layers
    state: dict = {"expert": None, "capture": None, "captured": {}, "mixed": {}}

    def attention(
        module, query, key, value, attention_mask, dropout=0.0, scaling=None, softcap=None, **_
    ):
        li = module.layer_idx
        if li == state["capture"]:
            state["captured"][state["expert"]] = (key, value)
        if li in state["mixed"]:
            key, value = state["mixed"][li]
        groups = query.shape[1] // key.shape[1]
        key, value = _repeat(key, groups), _repeat(value, groups)
        scaling = module.head_dim**-0.5 if scaling is None else scaling
        w = query @ key.transpose(2, 3) * scaling
        if softcap is not None:
            w = torch.tanh(w / softcap) * softcap
        if attention_mask is not None:
            w = w + attention_mask
        w = nn.functional.softmax(w, dim=-1, dtype=torch.float32).to(query.dtype)
        return (w @ value).transpose(1, 2).contiguous(), None

    def run_all():
        outs = []
        for e, m in enumerate(models):
            state["expert"] = e
            ids = input_ids.clamp(max=m.get_input_embeddings().weight.shape[0] - 1)
            outs.append(
                m(input_ids=ids, position_ids=position_ids, attention_mask=attention_mask).logits
            )
        return outs

    sel = route[:, None, :, None]
    with _kernel(models, attention):
        for li in range(n_layers):
            state["capture"], state["captured"] = li, {}
            run_all()
            kv = state["captured"]
            k = sum(torch.where(sel == e, kv[e][0], 0) for e in range(len(models)))
            v = sum(torch.where(sel == e, kv[e][1], 0) for e in range(len(models)))
            state["mixed"][li] = (k, v)
        state["capture"] = None
        logits = run_all()
    return [lg[route == e] for e, lg in enumerate(logits)]
