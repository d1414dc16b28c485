"""A small causal transformer over input vectors (pre-norm, RoPE, SDPA) with its own KV cache.

The embedded speech output's unit LM. ``forward(x [B, T, d], positions [B, T], valid [B, T])``
is the training path (causal + key padding); ``forward(x [1, T, d], positions [1, T],
cache=LMCache)`` the streaming one: keys and values after RoPE are appended to the cache and only
its last ``context`` rows are kept (a sliding window; positions are absolute, never derived from
the cache's length).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class UnitLMConfig:
    """Sizes of the unit LM (``context``: cached positions kept while streaming)."""

    d_model: int = 256
    layers: int = 4
    heads: int = 4
    ff: int = 1024
    context: int = 1024
    rope_theta: float = 10_000.0
    dropout: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class LMCache:
    """Per layer, key and value buffers ``[1, heads, capacity, head_dim]`` (after RoPE); the first
    ``length`` rows are the cached positions (written in place: no copy per token)."""

    keys: list[torch.Tensor] = field(default_factory=list)
    values: list[torch.Tensor] = field(default_factory=list)
    length: int = 0

    def reserve(self, layers: int, heads: int, head_dim: int, n: int, dtype: torch.dtype) -> None:
        """Room for ``n`` rows in every layer (grown by doubling, the rows kept)."""
        cap = self.keys[0].shape[2] if self.keys else 0
        if n <= cap:
            return
        new = max(n, 2 * cap, 64)
        shape = (1, heads, new, head_dim)
        grow = [torch.zeros(shape, dtype=dtype) for _ in range(2 * layers)]
        for old, buf in zip([*self.keys, *self.values], grow, strict=False):
            buf[:, :, : self.length] = old[:, :, : self.length]
        self.keys, self.values = grow[:layers], grow[layers:]

    def keep_last(self, n: int) -> None:
        """Drop all but the last ``n`` rows (the sliding window)."""
        if self.length <= n:
            return
        for buf in (*self.keys, *self.values):
            buf[:, :, :n] = buf[:, :, self.length - n : self.length].clone()
        self.length = n


def _rope_tables(
    pos: torch.Tensor, head_dim: int, theta: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """cos, sin ``[B, 1, T, head_dim / 2]`` of positions ``[B, T]``."""
    inv = theta ** (
        -torch.arange(0, head_dim, 2, dtype=torch.float32, device=pos.device) / head_dim
    )
    ang = pos.float()[:, None, :, None] * inv
    return ang.cos(), ang.sin()


def _rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate ``x`` ``[B, H, T, hd]`` (half-split RoPE) by the tables of its positions."""
    hd = x.shape[-1]
    a, b = x[..., : hd // 2], x[..., hd // 2 :]
    return torch.cat([a * cos - b * sin, a * sin + b * cos], dim=-1)


class _Layer(nn.Module):
    def __init__(self, c: UnitLMConfig) -> None:
        super().__init__()
        self.c = c
        self.norm1, self.norm2 = nn.LayerNorm(c.d_model), nn.LayerNorm(c.d_model)
        self.qkv = nn.Linear(c.d_model, 3 * c.d_model)
        self.proj = nn.Linear(c.d_model, c.d_model)
        self.ff = nn.Sequential(nn.Linear(c.d_model, c.ff), nn.GELU(), nn.Linear(c.ff, c.d_model))
        self.drop = nn.Dropout(c.dropout)

    def forward(
        self,
        x: torch.Tensor,
        rope: tuple[torch.Tensor, torch.Tensor],
        mask: torch.Tensor | None,
        cache: LMCache | None,
        i: int,
    ) -> torch.Tensor:
        b, t, d = x.shape
        h = self.c.heads
        q, k, v = self.qkv(self.norm1(x)).view(b, t, 3, h, d // h).permute(2, 0, 3, 1, 4)
        q, k = _rope(q, *rope), _rope(k, *rope)
        if cache is not None:  # write this call's rows after the cached ones, attend to all
            past = cache.length
            cache.keys[i][:, :, past : past + t] = k
            cache.values[i][:, :, past : past + t] = v
            k, v = cache.keys[i][:, :, : past + t], cache.values[i][:, :, : past + t]
        a = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        if self.c.dropout:
            x = x + self.drop(self.proj(a.transpose(1, 2).reshape(b, t, d)))
            return x + self.drop(self.ff(self.norm2(x)))
        x = x + self.proj(a.transpose(1, 2).reshape(b, t, d))
        return x + self.ff(self.norm2(x))


class CausalLM(nn.Module):
    """Pre-norm causal transformer over vectors: ``[B, T, d_model] -> [B, T, d_model]``."""

    def __init__(self, config: UnitLMConfig | None = None) -> None:
        super().__init__()
        self.config = c = config or UnitLMConfig()
        if c.d_model % c.heads or (c.d_model // c.heads) % 2:
            raise ValueError(f"d_model {c.d_model} must split into {c.heads} even-sized heads")
        self.layers = nn.ModuleList(_Layer(c) for _ in range(c.layers))
        self.norm = nn.LayerNorm(c.d_model)

    def forward(
        self,
        x: torch.Tensor,
        positions: torch.Tensor,
        valid: torch.Tensor | None = None,
        cache: LMCache | None = None,
    ) -> torch.Tensor:
        """x [B, T, d]; positions [B, T]; valid [B, T] (keys that are real, training); cache: a
        1-item ``LMCache`` to attend to and append to (streaming)."""
        c = self.config
        b, t, _ = x.shape
        hd = c.d_model // c.heads
        past = 0
        if cache is not None:
            past = cache.length
            cache.reserve(c.layers, c.heads, hd, past + t, x.dtype)
        mask = None  # one new row attends to every cached one: no mask needed
        if t > 1 or valid is not None:
            causal = torch.ones(t, past + t, dtype=torch.bool, device=x.device).tril(past)
            mask = causal[None, None].expand(b, 1, t, past + t)
            if valid is not None:
                mask = mask & valid[:, None, None, :].bool()
        rope = _rope_tables(positions, hd, c.rope_theta)
        for i, layer in enumerate(self.layers):
            x = layer(x, rope, mask, cache, i)
        if cache is not None:
            cache.length = past + t
            cache.keep_last(c.context)
        return self.norm(x)
