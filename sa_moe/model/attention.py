"""Joint attention: each expert runs its own norm, Q/K/V and RoPE on its own tokens (through its
architecture adapter); the rows are put back in sequence order; one SDPA call covers the whole
sequence; each expert then takes its rows back for its O projection, residual and MLP. No token
touches another expert's weights."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import nn

from .cache import UnifiedKVCache

if TYPE_CHECKING:
    from sa_moe.architectures.base import Architecture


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


def _rows(routing: Routing, values: list[float], n: int, like: torch.Tensor) -> torch.Tensor:
    """One value per sequence row [B*T] from one value per expert."""
    out = like.new_zeros(n)
    for v, idx in zip(values, routing.index, strict=True):
        out.index_fill_(0, idx, v)
    return out


def eager_attention(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    mask: torch.Tensor | None,
    causal: bool,
    scale: float,
    softcap: torch.Tensor | None,
    dropout: float,
) -> torch.Tensor:
    """The fallback for soft-capped logits (SDPA cannot cap), as HF's eager attention computes it.

    q [B, H, T, d], k/v [B, Hkv, K, d]; mask bool [B, 1, T, K] or None (causal or all visible);
    softcap [B, 1, T, 1] per query row (0 = none). Returns [B, H, T, d].
    """
    groups = q.shape[1] // k.shape[1]
    if groups > 1:
        k, v = k.repeat_interleave(groups, 1), v.repeat_interleave(groups, 1)
    s = torch.matmul(q, k.transpose(2, 3)) * scale
    if softcap is not None:
        capped = softcap > 0
        c = torch.where(capped, softcap, torch.ones_like(softcap))
        s = torch.where(capped, torch.tanh(s / c) * c, s)
    if mask is None and causal:
        t, n = q.shape[2], k.shape[2]
        mask = torch.ones(t, n, dtype=torch.bool, device=q.device).tril(n - t)
    if mask is not None:
        s = s.masked_fill(~mask, float("-inf"))
    p = F.dropout(s.softmax(-1, dtype=torch.float32).to(q.dtype), p=dropout)
    return torch.matmul(p, v)


def joint_layer(
    archs: list[Architecture],
    layers: list[nn.Module],
    hidden: list[torch.Tensor],
    rope: list[tuple[torch.Tensor, torch.Tensor] | None],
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

    archs[e]: expert e's architecture adapter; layers[e]: its HF decoder layer; hidden[e]:
    [N_e, hidden_e] residual stream of expert e's tokens; rope[e]: (cos, sin) [N_e, rot_dim] at
    those tokens' global positions, or None (no RoPE at this layer); mask: bool [B, 1, T, K]
    (True = attend), or None with ``causal`` (plain causal attention) or without it (every key
    visible). Per-expert softmax scales are folded into q, so the layer stays one SDPA call; a
    layer where some expert soft-caps its logits runs ``eager_attention`` instead.
    Returns the new residual streams, hidden[e] -> [N_e, hidden_e].
    """
    specs = [a.layers[layer_idx] for a in archs]
    active = [e for e, n in enumerate(routing.counts) if n]
    ref = specs[active[0]].scale
    softcaps = [specs[e].softcap or 0.0 for e in range(len(specs))]
    capped = any(softcaps[e] for e in active)
    # One [B*T, heads + 2 * kv_heads, head_dim] buffer in sequence order, q | k | v along the
    # head axis: each expert writes its rotated q, k and its v rows straight into it (one copy).
    qkv: torch.Tensor | None = None
    n_heads = n_kv = head_dim = 0
    for e in active:
        layer, h, idx = layers[e], hidden[e], routing.index[e]
        q, k, v = archs[e].qkv(layer, h)
        if rope[e] is not None:
            q, k = archs[e].rotate(q, k, *rope[e])
        if specs[e].scale != ref:
            q = q * (specs[e].scale / ref)
        n_heads, n_kv, head_dim = q.shape[1], k.shape[1], q.shape[2]
        rows = torch.cat([q, k, v], 1)
        if routing.inverse is None:  # one expert owns every row: no scatter needed
            qkv = rows
            break
        if qkv is None:
            qkv = h.new_empty(batch * seq, n_heads + 2 * n_kv, head_dim)
        qkv.index_copy_(0, idx, rows)
    qkv = qkv.view(batch, seq, n_heads + 2 * n_kv, head_dim).transpose(1, 2)
    q, k, v = qkv.split([n_heads, n_kv, n_kv], dim=1)
    if cache is not None:
        k, v = cache.kv(layer_idx, k, v, write=write_cache)
    if capped:
        caps = _rows(routing, softcaps, batch * seq, q).view(batch, 1, seq, 1)
        out = eager_attention(q, k, v, mask, causal, ref, caps, dropout)
    else:
        out = F.scaled_dot_product_attention(
            q,
            k,
            v,
            attn_mask=mask,
            is_causal=causal and mask is None,
            dropout_p=dropout,
            scale=None if ref == head_dim**-0.5 else ref,
            enable_gqa=n_heads != n_kv,
        )
    out = out.transpose(1, 2).reshape(batch * seq, n_heads * head_dim)
    new_hidden = []
    for arch, layer, h, a, n in zip(
        archs, layers, hidden, routing.split(out), routing.counts, strict=True
    ):
        new_hidden.append(arch.post_attention(layer, h, a) if n else h)
    return new_hidden
