"""A causal Transformer speech encoder with chunked attention and a KV cache (encoder ablation).

Same front end and block interface as the Mamba encoder (`causal_transformer` in the registry).
Attention is chunk-causal: encoder frames are grouped in chunks of `chunk_size` frames (25 = one
1 s block at 25 Hz); a frame attends to every frame of its own chunk and of the previous
`left_chunks` chunks (all previous chunks when None). Rotary position embeddings use the frame's
absolute index, and the KV cache keeps post-RoPE keys, so streaming a chunk at a time equals the
whole-utterance forward with the same chunk mask. `step` emits a chunk once all its frames are
in: align `chunk_size` with the block (the speech-expert builder checks it).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from sa_moe.plugins.speech.encoder import CausalConvSubsampling, SubsamplingState


@dataclass
class CausalTransformerConfig:
    """Size and attention pattern of the causal Transformer encoder."""

    n_mels: int = 80
    hidden_size: int = 256
    num_layers: int = 4
    num_heads: int = 4
    ffn_mult: int = 4
    chunk_size: int = 25
    left_chunks: int | None = None
    rope_theta: float = 10_000.0
    subsampling_channels: int = 64

    @classmethod
    def preset(cls, name: str, **overrides: int | float | None) -> CausalTransformerConfig:
        """`tiny` (32 x 2, tests), `small` (256 x 4) or `large` (1024 x 24)."""
        presets = {
            "tiny": dict(hidden_size=32, num_layers=2, num_heads=2, subsampling_channels=8),
            "small": dict(hidden_size=256, num_layers=4, num_heads=4, subsampling_channels=64),
            "large": dict(hidden_size=1024, num_layers=24, num_heads=16, subsampling_channels=256),
        }
        if name not in presets:
            raise ValueError(
                f"unknown causal Transformer preset {name!r}; available: {sorted(presets)}"
            )
        return cls(**{**presets[name], **overrides})


def rotary(x: torch.Tensor, positions: torch.Tensor, theta: float) -> torch.Tensor:
    """Rotate-half RoPE of `x` `[B, H, T, Dh]` at absolute `positions` `[T]`."""
    dh = x.shape[-1]
    inv = 1.0 / theta ** (torch.arange(0, dh, 2, device=x.device, dtype=torch.float32) / dh)
    ang = positions.to(torch.float32)[:, None] * inv[None]  # [T, Dh/2]
    cos, sin = (
        torch.cat([ang, ang], -1).cos().to(x.dtype),
        torch.cat([ang, ang], -1).sin().to(x.dtype),
    )
    x1, x2 = x[..., : dh // 2], x[..., dh // 2 :]
    return x * cos + torch.cat([-x2, x1], dim=-1) * sin


def chunk_mask(
    q_pos: torch.Tensor, k_pos: torch.Tensor, chunk: int, left_chunks: int | None
) -> torch.Tensor:
    """Boolean `[Tq, Tk]`: query frame may attend key frame (same or earlier chunk, within window)."""
    qc, kc = (q_pos // chunk)[:, None], (k_pos // chunk)[None, :]
    mask = kc <= qc
    if left_chunks is not None:
        mask &= kc >= qc - left_chunks
    return mask


class EncoderLayer(nn.Module):
    """Pre-norm Transformer layer: chunked self-attention with RoPE, then a GELU MLP."""

    def __init__(self, cfg: CausalTransformerConfig) -> None:
        super().__init__()
        if cfg.hidden_size % cfg.num_heads:
            raise ValueError(
                f"hidden_size {cfg.hidden_size} is not divisible by num_heads {cfg.num_heads}"
            )
        self.cfg = cfg
        self.heads = cfg.num_heads
        self.norm1 = nn.LayerNorm(cfg.hidden_size)
        self.qkv = nn.Linear(cfg.hidden_size, 3 * cfg.hidden_size)
        self.out = nn.Linear(cfg.hidden_size, cfg.hidden_size)
        self.norm2 = nn.LayerNorm(cfg.hidden_size)
        self.mlp = nn.Sequential(
            nn.Linear(cfg.hidden_size, cfg.ffn_mult * cfg.hidden_size),
            nn.GELU(),
            nn.Linear(cfg.ffn_mult * cfg.hidden_size, cfg.hidden_size),
        )

    def forward(
        self,
        x: torch.Tensor,
        positions: torch.Tensor,
        past: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """`x` `[B, T, D]` at `positions` `[T]` (+ cached (K, V, key positions)) -> (out, new cache)."""
        b, t, d = x.shape
        q, k, v = (
            self.qkv(self.norm1(x))
            .view(b, t, 3, self.heads, d // self.heads)
            .permute(2, 0, 3, 1, 4)
        )
        q, k = rotary(q, positions, self.cfg.rope_theta), rotary(k, positions, self.cfg.rope_theta)
        k_pos = positions
        if past is not None:
            k, v, k_pos = (
                torch.cat([past[0], k], 2),
                torch.cat([past[1], v], 2),
                torch.cat([past[2], positions]),
            )
        mask = chunk_mask(positions, k_pos, self.cfg.chunk_size, self.cfg.left_chunks)
        attn = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        x = x + self.out(attn.transpose(1, 2).reshape(b, t, d))
        x = x + self.mlp(self.norm2(x))
        return x, (k, v, k_pos)


@dataclass
class TransformerEncoderState:
    """Streaming state: subsampling buffers, frames waiting for their chunk, per-layer KV cache."""

    subsampling: SubsamplingState
    pending: torch.Tensor  # [B, t < chunk_size, D] subsampled frames of the open chunk
    cache: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None]
    frames: int = 0  # encoder frames emitted so far (= position of the next chunk's first frame)


class CausalTransformerEncoder(nn.Module):
    """Causal (chunked) Transformer encoder: `[B, T, 80]` log-mel -> `[B, T // 4, D]` at 25 Hz.

    Registered as encoder `causal_transformer`.
    """

    subsampling = 4

    def __init__(self, config: CausalTransformerConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or CausalTransformerConfig()
        if cfg.chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1 encoder frame, got {cfg.chunk_size}")
        self.subsample = CausalConvSubsampling(
            cfg.n_mels, cfg.subsampling_channels, cfg.hidden_size
        )
        self.layers = nn.ModuleList(EncoderLayer(cfg) for _ in range(cfg.num_layers))
        self.norm = nn.LayerNorm(cfg.hidden_size)

    @property
    def output_dim(self) -> int:
        """Width of the encoder frames."""
        return self.config.hidden_size

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """Whole utterances: `[B, T, n_mels]` -> `[B, T // 4, D]` (chunk-causal attention)."""
        x, _ = self.subsample(feats)
        positions = torch.arange(x.shape[1], device=x.device)
        for layer in self.layers:
            x, _ = layer(x, positions)
        return self.norm(x)

    def init_state(self, batch_size: int) -> TransformerEncoderState:
        """Fresh state for `batch_size` streams (empty KV cache)."""
        ref = self.subsample.proj.weight
        return TransformerEncoderState(
            subsampling=SubsamplingState([None, None]),
            pending=ref.new_zeros(batch_size, 0, self.config.hidden_size),
            cache=[None] * len(self.layers),
        )

    def step(
        self, feats: torch.Tensor, state: TransformerEncoderState
    ) -> tuple[torch.Tensor, TransformerEncoderState]:
        """One chunk of log-mel `[B, t, n_mels]` -> the encoder frames of newly complete chunks `[B, t', D]`."""
        if state.pending.shape[0] != feats.shape[0]:
            raise ValueError(
                f"state is for batch size {state.pending.shape[0]}, features have {feats.shape[0]}; "
                "call init_state(batch_size) for this stream"
            )
        cfg = self.config
        x, sub = self.subsample(feats, state.subsampling)
        x = torch.cat([state.pending, x], dim=1)
        n = (x.shape[1] // cfg.chunk_size) * cfg.chunk_size
        x, pending = x[:, :n], x[:, n:]
        if n == 0:
            return x, TransformerEncoderState(sub, pending, state.cache, state.frames)
        positions = torch.arange(state.frames, state.frames + n, device=x.device)
        # keys the next chunk may still attend to: its own chunk back to `left_chunks` chunks
        first_kept = None
        if cfg.left_chunks is not None:
            first_kept = ((state.frames + n) // cfg.chunk_size - cfg.left_chunks) * cfg.chunk_size
        cache = []
        for layer, past in zip(self.layers, state.cache, strict=True):
            x, (k, v, k_pos) = layer(x, positions, past)
            if first_kept is not None:
                keep = k_pos >= first_kept
                k, v, k_pos = k[:, :, keep], v[:, :, keep], k_pos[keep]
            cache.append((k, v, k_pos))
        return self.norm(x), TransformerEncoderState(sub, pending, cache, state.frames + n)


def build_causal_transformer_encoder(
    preset: str = "small", **overrides: int | float | None
) -> CausalTransformerEncoder:
    """Build the `causal_transformer` encoder from a preset (`tiny`/`small`/`large`) plus overrides."""
    return CausalTransformerEncoder(CausalTransformerConfig.preset(preset, **overrides))
