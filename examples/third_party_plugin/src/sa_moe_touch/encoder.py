"""A streaming force/torque encoder: readings of one time block -> a few embeddings."""

from __future__ import annotations

import torch
from torch import nn

from sa_moe.errors import SaMoeError


class TouchEncoderError(SaMoeError, ValueError):
    """Force/torque readings or settings the encoder cannot use."""


#: statistics per channel and window: mean, standard deviation, peak |x|, change (last - first)
STATS = 4


class ForceTorqueEncoder(nn.Module):
    """Encode a 6-axis force/torque stream block by block.

    A block of ``rate_hz * block_seconds`` samples is cut into ``embeddings_per_block`` equal
    windows; each window becomes per-channel statistics (mean, std, peak, change) of the
    readings scaled by ``force_scale`` (N, channels 0-2) and ``torque_scale`` (N m, 3-5), then an
    MLP maps them to ``out_dim`` (the touch expert's hidden size). Windows never look across
    their own boundaries, so encoding block by block equals encoding the whole stream.
    """

    def __init__(
        self,
        *,
        out_dim: int,
        channels: int = 6,
        rate_hz: float = 100.0,
        block_seconds: float = 1.0,
        embeddings_per_block: int = 4,
        hidden: int = 64,
        force_scale: float = 20.0,
        torque_scale: float = 2.0,
    ) -> None:
        super().__init__()
        self.channels = channels
        self.block_seconds = float(block_seconds)
        self.embeddings_per_block = embeddings_per_block
        self.set_rate(rate_hz)
        scale = torch.full((channels,), float(force_scale))
        scale[3:] = float(torque_scale)
        self.register_buffer("scale", scale, persistent=False)
        self.mlp = nn.Sequential(
            nn.Linear(channels * STATS, hidden), nn.GELU(), nn.Linear(hidden, out_dim)
        )
        self.out_dim = out_dim

    def set_rate(self, rate_hz: float) -> None:
        """Readings per second of the stream (the env's); recomputes the window."""
        samples = rate_hz * self.block_seconds
        if abs(samples - round(samples)) > 1e-6 or round(samples) % self.embeddings_per_block:
            raise TouchEncoderError(
                f"ForceTorqueEncoder: a {self.block_seconds} s block at {rate_hz} Hz has "
                f"{samples:g} samples, which {self.embeddings_per_block} windows cannot split "
                "evenly; choose embeddings_per_block dividing the samples per block"
            )
        self.rate_hz = float(rate_hz)
        self.samples_per_block = round(samples)
        self.window = self.samples_per_block // self.embeddings_per_block

    def forward(self, readings: torch.Tensor) -> torch.Tensor:
        """readings [B, S, channels] (S a multiple of the window) -> embeddings [B, S / window, out_dim]."""
        if readings.ndim != 3 or readings.shape[-1] != self.channels:
            raise TouchEncoderError(
                f"ForceTorqueEncoder: readings must be [batch, samples, {self.channels}], got "
                f"{tuple(readings.shape)}"
            )
        b, s, c = readings.shape
        if s == 0 or s % self.window:
            raise TouchEncoderError(
                f"ForceTorqueEncoder: {s} samples is not a positive multiple of the "
                f"{self.window}-sample window; feed whole blocks of {self.samples_per_block}"
            )
        if not torch.isfinite(readings).all():
            raise TouchEncoderError(
                "ForceTorqueEncoder: readings contain NaN or inf; check the sensor"
            )
        x = (readings / self.scale).reshape(b, s // self.window, self.window, c)
        feats = torch.cat(
            [x.mean(2), x.std(2, unbiased=False), x.abs().amax(2), x[:, :, -1] - x[:, :, 0]], dim=-1
        )
        return self.mlp(feats.to(self.mlp[0].weight.dtype))
