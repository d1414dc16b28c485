"""80-bin log-mel filterbank at 100 frames/s in torch, whole-stream and streaming.

Kaldi-style fbank (25 ms povey window, 10 ms hop, DC removal, pre-emphasis 0.97, 512-point FFT,
80 mel bins from 20 Hz to 8 kHz on the Kaldi mel scale, natural log), with the filter matrix from
`transformers.audio_utils.mel_filter_bank`.

Framing is causal and block-exact: the stream is preceded by `win - hop` (240) zero samples, so
frame `k` covers samples `[160 k - 240, 160 k + 160)` and ends on a hop boundary. A stream of
`S` samples therefore has exactly `S // 160` frames: a 1 s block (16000 samples) adds 100 frames,
a 0.48 s block (7680) adds 48, and no frame waits for audio from the next block.
`StreamingFbank` carries the last `win - hop` samples (plus any remainder of a hop) across
calls, so features of a stream cut into blocks equal the whole-stream features exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class FbankConfig:
    """Parameters of the log-mel front end (defaults: the paper's 80-bin fbank at 16 kHz)."""

    sample_rate: int = 16_000
    n_mels: int = 80
    win_length: int = 400  # 25 ms
    hop_length: int = 160  # 10 ms -> 100 frames/s
    n_fft: int = 512
    preemphasis: float = 0.97
    remove_dc_offset: bool = True
    low_freq: float = 20.0
    high_freq: float = 8000.0
    int16_scale: bool = True  # Kaldi computes on int16-scaled samples
    mel_floor: float = float(np.finfo(np.float32).eps)

    @property
    def frames_per_second(self) -> float:
        """Feature frame rate (100 for a 10 ms hop at 16 kHz)."""
        return self.sample_rate / self.hop_length


def povey_window(length: int) -> torch.Tensor:
    """Kaldi's povey window `(0.5 - 0.5 cos(2 pi n / (N - 1))) ** 0.85`, float64 `[length]`."""
    n = torch.arange(length, dtype=torch.float64)
    return (0.5 - 0.5 * torch.cos(2 * torch.pi * n / (length - 1))) ** 0.85


class LogMelFbank(nn.Module):
    """Log-mel filterbank of whole streams: `[B, S]` or `[S]` samples -> `[B, S // hop, n_mels]`."""

    def __init__(self, config: FbankConfig | None = None) -> None:
        super().__init__()
        from transformers.audio_utils import mel_filter_bank

        self.config = cfg = config or FbankConfig()
        if cfg.win_length < cfg.hop_length:
            raise ValueError(
                f"win_length {cfg.win_length} < hop_length {cfg.hop_length}; frames would skip samples"
            )
        mel = mel_filter_bank(
            num_frequency_bins=cfg.n_fft // 2 + 1,
            num_mel_filters=cfg.n_mels,
            min_frequency=cfg.low_freq,
            max_frequency=cfg.high_freq,
            sampling_rate=cfg.sample_rate,
            norm=None,
            mel_scale="kaldi",
            triangularize_in_mel_space=True,
        )
        self.register_buffer(
            "mel_filters", torch.from_numpy(mel), persistent=False
        )  # [F, n_mels] f64
        self.register_buffer("window", povey_window(cfg.win_length), persistent=False)

    @property
    def context(self) -> int:
        """Samples of left context a frame needs beyond its own hop (`win - hop`)."""
        return self.config.win_length - self.config.hop_length

    def frames_to_logmel(self, padded: torch.Tensor) -> torch.Tensor:
        """Features of every full window of already left-padded samples `[B, S'] -> [B, n, n_mels]`.

        Computed in float64 and returned as float32, so a frame's value does not depend on how
        many other frames share the call (the streaming/whole equality is exact).
        """
        cfg = self.config
        x = padded.to(torch.float64)
        if cfg.int16_scale:
            x = x * 32768.0
        if x.shape[-1] < cfg.win_length:
            return x.new_zeros(x.shape[0], 0, cfg.n_mels).float()
        frames = x.unfold(-1, cfg.win_length, cfg.hop_length)  # [B, n, win]
        if cfg.remove_dc_offset:
            frames = frames - frames.mean(-1, keepdim=True)
        if cfg.preemphasis:
            first = frames[..., :1] * (1.0 - cfg.preemphasis)
            frames = torch.cat(
                [first, frames[..., 1:] - cfg.preemphasis * frames[..., :-1]], dim=-1
            )
        frames = frames * self.window
        power = torch.fft.rfft(frames, n=cfg.n_fft).abs().pow(2)  # [B, n, F]
        mel = torch.clamp(power @ self.mel_filters, min=cfg.mel_floor)
        return mel.log().float()

    def forward(self, wave: torch.Tensor) -> torch.Tensor:
        """Log-mel of whole streams `[B, S]` (or `[S]`) -> `[B, S // hop, n_mels]` float32."""
        if wave.ndim == 1:
            wave = wave[None]
        if wave.ndim != 2:
            raise ValueError(
                f"LogMelFbank expects [B, samples] or [samples], got {tuple(wave.shape)}"
            )
        padded = nn.functional.pad(wave, (self.context, 0))
        return self.frames_to_logmel(padded)


class StreamingFbank:
    """Log-mel of a stream fed in chunks; concatenated outputs equal `LogMelFbank(whole stream)`.

    Each call to `push(chunk [B, s])` returns the frames whose windows are complete,
    `[B, n, n_mels]`; samples still needed by later frames are carried over. `reset()` starts a
    new stream.
    """

    def __init__(self, fbank: LogMelFbank | None = None) -> None:
        self.fbank = fbank or LogMelFbank()
        self._buffer: torch.Tensor | None = None

    def reset(self) -> None:
        """Forget the carried-over samples (start a new stream)."""
        self._buffer = None

    def push(self, chunk: torch.Tensor) -> torch.Tensor:
        """Append `chunk` `[B, s]` (or `[s]`) of samples; return the newly complete frames `[B, n, n_mels]`."""
        if chunk.ndim == 1:
            chunk = chunk[None]
        if chunk.ndim != 2:
            raise ValueError(
                f"StreamingFbank.push expects [B, samples] or [samples], got {tuple(chunk.shape)}"
            )
        cfg = self.fbank.config
        if self._buffer is None:
            self._buffer = chunk.new_zeros(chunk.shape[0], self.fbank.context)
        elif self._buffer.shape[0] != chunk.shape[0]:
            raise ValueError(
                f"stream batch size changed from {self._buffer.shape[0]} to {chunk.shape[0]}; "
                "call reset() before starting a stream with another batch size"
            )
        buf = torch.cat([self._buffer, chunk.to(self._buffer.dtype)], dim=-1)
        n = (
            0
            if buf.shape[-1] < cfg.win_length
            else (buf.shape[-1] - cfg.win_length) // cfg.hop_length + 1
        )
        feats = self.fbank.frames_to_logmel(
            buf[:, : (n - 1) * cfg.hop_length + cfg.win_length] if n else buf[:, :0]
        )
        self._buffer = buf[:, n * cfg.hop_length :]
        return feats
