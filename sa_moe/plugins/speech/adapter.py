"""Frame concatenation + the 2-layer MLP adapter into the speech expert's embedding space.

As released: every `segment` consecutive encoder frames (5 at 25 Hz for the 1 s block, 6 for the
0.48 s block) are concatenated into one vector, then
`Linear(enc_dim * segment -> hidden) -> ReLU -> Linear(hidden -> expert_hidden)`.
"""

from __future__ import annotations

import torch
from torch import nn


class FrameConcatAdapter(nn.Module):
    """`[B, T, enc_dim]` encoder frames -> `[B, T // segment, expert_hidden]` expert embeddings.

    `T` must be a multiple of `segment` (the speech expert feeds whole blocks; use
    `StreamingFrameConcat` to buffer an unaligned stream).
    """

    def __init__(self, enc_dim: int, segment: int, hidden: int, expert_hidden: int) -> None:
        super().__init__()
        if segment < 1:
            raise ValueError(f"segment must be >= 1 frame, got {segment}")
        self.enc_dim, self.segment = enc_dim, segment
        self.mlp = nn.Sequential(
            nn.Linear(enc_dim * segment, hidden), nn.ReLU(), nn.Linear(hidden, expert_hidden)
        )

    @property
    def output_dim(self) -> int:
        """Width of the produced embeddings (the speech expert's hidden size)."""
        return self.mlp[-1].out_features

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """`[B, T, enc_dim]` -> `[B, T // segment, expert_hidden]`."""
        b, t, d = frames.shape
        if d != self.enc_dim:
            raise ValueError(f"adapter expects encoder frames of width {self.enc_dim}, got {d}")
        if t % self.segment:
            raise ValueError(
                f"{t} encoder frames is not a multiple of the concatenation segment {self.segment}; "
                "feed whole blocks (pad the last partial block) or buffer with StreamingFrameConcat"
            )
        return self.mlp(frames.reshape(b, t // self.segment, self.segment * d))


class StreamingFrameConcat:
    """Buffers encoder frames of a stream and releases whole segments `[B, segment * n, D]`."""

    def __init__(self, segment: int) -> None:
        self.segment = segment
        self._pending: torch.Tensor | None = None

    def reset(self) -> None:
        """Drop buffered frames (start a new stream)."""
        self._pending = None

    def push(self, frames: torch.Tensor) -> torch.Tensor:
        """Append `[B, t, D]`; return the longest prefix that is a whole number of segments."""
        x = frames if self._pending is None else torch.cat([self._pending, frames], dim=1)
        n = (x.shape[1] // self.segment) * self.segment
        self._pending = x[:, n:]
        return x[:, :n]
