"""Joint attention: each expert runs its own norm, Q/K/V and RoPE on its own tokens; the rows are
put back in sequence order; one SDPA call covers the whole sequence; each expert then takes its
rows back for its O projection, residual and MLP. No token touches another expert's weights."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .cache import UnifiedKVCache


@dataclass
class Routing:
    """Where each expert's tokens sit in the flattened [B*T] sequence.

    index[e]: LongTensor [N_e], flat positions of expert e's tokens in row-major (b, t) order;
    order = cat(index) and inverse = its inverse permutation (None when one expert owns all).
    """

    index: list[torch.Tensor]
    inverse: torch.Tensor | None
    counts: list[int]

    @classmethod
    def build(cls, route: torch.Tensor, num_experts: int) -> Routing:
        """route: LongTensor [B*T] of expert ids."""
        flat = route.reshape(-1)
        if flat.numel() == 0 or num_experts == 1 or bool((flat == flat[0]).all()):
            only = int(flat[0]) if flat.numel() else 0
            index = [
                torch.arange(flat.numel(), device=flat.device) if e == only else flat.new_zeros(0)
                for e in range(num_experts)
            ]
            return cls(index, None, [i.numel() for i in index])
        order = torch.argsort(flat, stable=True)
        counts = torch.bincount(flat, minlength=num_experts).tolist()
        index = list(order.split(counts))
        inverse = torch.empty_like(order)
        inverse[order] = torch.arange(order.numel(), device=order.device)
        return cls(index, inverse, counts)

    def merge(self, parts: list[torch.Tensor]) -> torch.Tensor:
        """Per-expert rows [N_e, ...] -> sequence order [B*T, ...]."""
        if self.inverse is None:
            return next(p for p, c in zip(parts, self.counts, strict=True) if c)
        return torch.cat([p for p, c in zip(parts, self.counts, strict=True) if c]).index_select(
            0, self.inverse
        )

    def split(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Sequence order [B*T, ...] -> per-expert rows [N_e, ...]."""
        if self.inverse is None:
            return [x if c else x[:0] for c in self.counts]
        return list(x.index_select(0, torch.cat(self.index)).split(self.counts))


def rotate_half(x: torch.Tensor) -> torch.Tensor:
    """[..., d] -> [..., d]: (x1, x2) -> (-x2, x1), the rotation RoPE pairs with sin."""
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat((-x2, x1), dim=-1)


def apply_rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """x [N, heads, head_dim]; cos/sin [N, 1, head_dim] -> rotated x (as HF Llama does)."""
    return x * cos + rotate_half(x) * sin


def joint_layer(
    layers: list[nn.Module],
    hidden: list[torch.Tensor],
    rope: list[tuple[torch.Tensor, torch.Tensor]],
    routing: Routing,
    batch: int,
    seq: int,
    mask: torch.Tensor | None,
    *,
    layer_idx: int,
    cache: UnifiedKVCache | None,
    write_cache: bool,
    dropout: float,
    causal: bool = True,
) -> list[torch.Tensor]:
    """One SA-MoE layer.

    layers[e]: expert e's HF decoder layer; hidden[e]: [N_e, hidden_e] residual stream of expert
    e's tokens; rope[e]: (cos, sin) [N_e, 1, head_dim] at those tokens' global positions;
    mask: bool [B, 1, T, K] (True = attend), or None with ``causal`` (plain causal attention)
    or without it (one new token that attends to every cached row).
    Returns the new residual streams, hidden[e] -> [N_e, hidden_e].
    """
    # One [B*T, heads + 2 * kv_heads, head_dim] buffer in sequence order, q | k | v along the
    # head axis: each expert writes its rotated q, k and its v rows straight into it (one copy).
    qkv: torch.Tensor | None = None
    n_heads = n_kv = head_dim = 0
    for layer, h, (cos, sin), n, idx in zip(
        layers, hidden, rope, routing.counts, routing.index, strict=True
    ):
        if n == 0:
            continue
        attn = layer.self_attn
        head_dim = attn.head_dim
        x = layer.input_layernorm(h)
        q = attn.q_proj(x).view(n, -1, head_dim)
        k = attn.k_proj(x).view(n, -1, head_dim)
        v = attn.v_proj(x).view(n, -1, head_dim)
        if getattr(attn, "q_norm", None) is not None:  # Qwen3-style per-head norms
            q, k = attn.q_norm(q), attn.k_norm(k)
        n_heads, n_kv = q.shape[1], k.shape[1]
        if qkv is None:
            qkv = h.new_empty(batch * seq, n_heads + 2 * n_kv, head_dim)
        if routing.inverse is None:  # one expert owns every row: no scatter needed
            qkv = torch.cat([apply_rope(torch.cat([q, k], 1), cos, sin), v], 1)
            break
        qkv.index_copy_(0, idx, torch.cat([apply_rope(torch.cat([q, k], 1), cos, sin), v], 1))
    qkv = qkv.view(batch, seq, n_heads + 2 * n_kv, head_dim).transpose(1, 2)
    q, k, v = qkv.split([n_heads, n_kv, n_kv], dim=1)
    if cache is not None:
        k, v = cache.kv(layer_idx, k, v, write=write_cache)
    out = F.scaled_dot_product_attention(
        q,
        k,
        v,
        attn_mask=mask,
        is_causal=causal,
        dropout_p=dropout,
        enable_gqa=n_heads != n_kv,
    )
    out = out.transpose(1, 2).reshape(batch * seq, n_heads * head_dim)
    new_hidden = []
    for layer, h, a, n in zip(layers, hidden, routing.split(out), routing.counts, strict=True):
        if n == 0:
            new_hidden.append(h)
            continue
        h = h + layer.self_attn.o_proj(a)
        h = h + layer.mlp(layer.post_attention_layernorm(h))
        new_hidden.append(h)
    return new_hidden
