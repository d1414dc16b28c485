"""What every streaming speech encoder shares: the block interface and causal conv subsampling.

An encoder maps log-mel frames at 100 Hz to encoder frames at 25 Hz. It has two entry points that
must agree to 1e-5:

- `forward(feats [B, T, n_mels]) -> [B, T // 4, D]`: the whole utterance at once (training);
- `step(feats [B, t, n_mels], state) -> ([B, t', D], state)`: one chunk of a stream, carrying
  every piece of state (conv buffers, SSM states, KV caches) in the explicit `state` object that
  `init_state(batch_size)` returns. Block k costs only block k's frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import torch
from torch import nn


@runtime_checkable
class StreamingSpeechEncoder(Protocol):
    """The block interface of a speech encoder plugin (`mamba_streaming`, `causal_transformer`)."""

    output_dim: int
    subsampling: int

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """Whole utterance: `[B, T, n_mels] -> [B, T // subsampling, output_dim]`."""
        ...

    def init_state(self, batch_size: int) -> Any:
        """Fresh streaming state for `batch_size` streams."""
        ...

    def step(self, feats: torch.Tensor, state: Any) -> tuple[torch.Tensor, Any]:
        """One chunk `[B, t, n_mels]` -> newly complete encoder frames `[B, t', output_dim]`."""
        ...


class StreamingCausalConv2d(nn.Module):
    """Conv2d over (time, freq), causal and strided in time, with its left context carried over.

    The input is padded on the left in time by `kernel - stride` frames, so output `t` sees
    input frames `[stride t - (kernel - stride), stride t + stride)`: it ends on the last frame
    of its stride window and never waits for a later one. `T` input frames give `T // stride`
    outputs; frames not yet consumed stay in the carried buffer.
    """

    def __init__(
        self, in_channels: int, out_channels: int, kernel: int = 3, stride: int = 2
    ) -> None:
        super().__init__()
        if kernel < stride:
            raise ValueError(
                f"kernel {kernel} < stride {stride}: frames between windows would be skipped"
            )
        self.kernel, self.stride = kernel, stride
        self.conv = nn.Conv2d(
            in_channels, out_channels, kernel, stride=stride, padding=(0, kernel // 2)
        )

    def init_buffer(self, x: torch.Tensor) -> torch.Tensor:
        """Zero left context `[B, C, kernel - stride, F]` shaped like input `x` `[B, C, T, F]`."""
        b, c, _, f = x.shape
        return x.new_zeros(b, c, self.kernel - self.stride, f)

    def forward(
        self, x: torch.Tensor, buffer: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """`x` `[B, C, T, F]` (+ carried buffer) -> (`[B, C', n, F']`, new buffer)."""
        buf = torch.cat([self.init_buffer(x) if buffer is None else buffer, x], dim=2)
        k, s = self.kernel, self.stride
        n = 0 if buf.shape[2] < k else (buf.shape[2] - k) // s + 1
        if n == 0:
            f_out = (x.shape[3] + 2 * (k // 2) - k) // s + 1
            y = x.new_zeros(x.shape[0], self.conv.out_channels, 0, f_out)
        else:
            y = self.conv(buf[:, :, : (n - 1) * s + k])
        return y, buf[:, :, n * s :]


@dataclass
class SubsamplingState:
    """Carried time context of the two subsampling convolutions."""

    buffers: list[torch.Tensor | None]


class CausalConvSubsampling(nn.Module):
    """Two causal stride-2 Conv2d + ReLU (100 Hz -> 25 Hz), then Linear to the encoder width.

    `[B, T, n_mels] -> [B, T // 4, out_dim]`. Features are first normalised with the global
    mean/std buffers `feature_mean`/`feature_std` (set them from data with
    `set_feature_stats`; defaults suit the Kaldi-scaled log-mel of `LogMelFbank`).
    """

    def __init__(self, n_mels: int, channels: int, out_dim: int) -> None:
        super().__init__()
        self.conv1 = StreamingCausalConv2d(1, channels)
        self.conv2 = StreamingCausalConv2d(channels, channels)
        freq = n_mels
        for conv in (self.conv1, self.conv2):
            freq = (freq + 2 * (conv.kernel // 2) - conv.kernel) // conv.stride + 1
        self.proj = nn.Linear(channels * freq, out_dim)
        self.n_mels = n_mels
        self.register_buffer("feature_mean", torch.full((n_mels,), 10.0))
        self.register_buffer("feature_std", torch.full((n_mels,), 4.0))

    subsampling = 4

    @torch.no_grad()
    def set_feature_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Set the global feature normalisation (`[n_mels]` each, e.g. from a training set)."""
        self.feature_mean.copy_(mean)
        self.feature_std.copy_(std.clamp_min(1e-5))

    def forward(
        self, feats: torch.Tensor, state: SubsamplingState | None = None
    ) -> tuple[torch.Tensor, SubsamplingState]:
        """`[B, T, n_mels]` (+ state) -> (`[B, n, out_dim]`, state); whole utterance when `state` is None."""
        if feats.ndim != 3 or feats.shape[-1] != self.n_mels:
            raise ValueError(f"expected features [B, T, {self.n_mels}], got {tuple(feats.shape)}")
        state = state or SubsamplingState([None, None])
        x = ((feats - self.feature_mean) / self.feature_std).unsqueeze(1)  # [B, 1, T, F]
        x, b1 = self.conv1(x, state.buffers[0])
        x, b2 = self.conv2(torch.relu(x), state.buffers[1])
        x = torch.relu(x)
        b, c, t, f = x.shape
        return self.proj(x.permute(0, 2, 1, 3).reshape(b, t, c * f)), SubsamplingState([b1, b2])
