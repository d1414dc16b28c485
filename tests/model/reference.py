"""The authors' way, written independently of sa_moe.model: every expert runs on every token,
K/V of each token are taken from its routed expert, and each expert's outputs are sliced."""

import torch
from transformers.models.llama.modeling_llama import apply_rotary_pos_emb, repeat_kv


def reference_forward(experts, input_ids, route, position_ids=None, key_mask=None):
    """Returns per-expert logits [N_e, V_e] in row-major order, like SAMoEOutput.logits."""
    B, T = input_ids.shape
    if position_ids is None:
        position_ids = torch.arange(T).expand(B, T)
    hs = []
    for ex in experts:
        ids = input_ids.clamp(max=ex.vocab_size - 1)
        hs.append(ex.embed_tokens(ids))
    rope = [ex.rotary(hs[e], position_ids) for e, ex in enumerate(experts)]
    allowed = torch.ones(T, T, dtype=torch.bool).tril()[None].expand(B, T, T).clone()
    if key_mask is not None:
        allowed &= key_mask[:, None, :].bool()
    allowed |= torch.eye(T, dtype=torch.bool)[None]
    n_layers = len(experts[0].layers)
    for li in range(n_layers):
        qs, ks, vs = [], [], []
        for e, ex in enumerate(experts):
            layer = ex.layers[li]
            at = layer.self_attn
            x = layer.input_layernorm(hs[e])
            q = at.q_proj(x).view(B, T, -1, at.head_dim).transpose(1, 2)
            k = at.k_proj(x).view(B, T, -1, at.head_dim).transpose(1, 2)
            v = at.v_proj(x).view(B, T, -1, at.head_dim).transpose(1, 2)
            q, k = apply_rotary_pos_emb(q, k, *rope[e])
            qs.append(q), ks.append(k), vs.append(v)
        sel = route[:, None, :, None]
        k = sum(torch.where(sel == e, ks[e], 0) for e in range(len(experts)))
        v = sum(torch.where(sel == e, vs[e], 0) for e in range(len(experts)))
        groups = qs[0].shape[1] // k.shape[1]
        k, v = repeat_kv(k, groups), repeat_kv(v, groups)
        new = []
        for e, ex in enumerate(experts):
            layer = ex.layers[li]
            w = qs[e] @ k.transpose(-1, -2) * layer.self_attn.head_dim**-0.5
            w = w.masked_fill(~allowed[:, None], float("-inf")).softmax(-1)
            a = (w @ v).transpose(1, 2).reshape(B, T, -1)
            h = hs[e] + layer.self_attn.o_proj(a)
            h = h + layer.mlp(layer.post_attention_layernorm(h))
            new.append(h)
        hs = new
    out = []
    for e, ex in enumerate(experts):
        logits = ex.lm_head(ex.norm(hs[e]))
        out.append(logits[route == e])
    return out
