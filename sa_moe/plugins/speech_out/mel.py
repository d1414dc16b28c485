"""The speech output's log-mel: what units quantise, the decoder predicts and the vocoder inverts.

Not the speech *input* fbank (``sa_moe.plugins.speech.features``: Kaldi povey window, pre-emphasis,
power mel, made for an encoder): this one is made to be inverted by Griffin-Lim. A periodic Hann
window of ``n_fft = 640`` samples (40 ms at 16 kHz), hop 160 (10 ms), magnitude spectrum, 80 Slaney
mel bins 0..8 kHz, natural log floored at ``1e-5``.

Framing (the vocoder uses the same): frame ``k`` is the window over samples ``[k h, k h + n_fft)``,
without centring; a waveform of ``S`` samples is padded with ``n_fft - h`` zeros at the end, so it
has exactly ``S // h`` frames, and overlap-adding frames ``0..k`` completes samples ``[0, (k+1) h)``.
A 25 Hz unit is ``frames_per_unit = 4`` consecutive frames: 640 samples, 40 ms.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class MelConfig:
    """The output log-mel (see the module docstring); ``frames_per_unit`` frames make a unit."""

    sample_rate: int = 16_000
    n_fft: int = 640
    hop_length: int = 160
    n_mels: int = 80
    f_min: float = 0.0
    f_max: float = 8000.0
    log_floor: float = 1e-5
    frames_per_unit: int = 4

    @property
    def unit_rate(self) -> float:
        """Units per second (25 Hz)."""
        return self.sample_rate / (self.hop_length * self.frames_per_unit)

    @property
    def samples_per_unit(self) -> int:
        """Samples one unit speaks (640)."""
        return self.hop_length * self.frames_per_unit

    @property
    def n_freqs(self) -> int:
        """Linear frequency bins (``n_fft // 2 + 1``)."""
        return self.n_fft // 2 + 1

    def to_dict(self) -> dict:
        return asdict(self)


class SynthMel:
    """Waveform <-> log-mel for synthesis: ``logmel(wave [S]) -> [S // hop, n_mels]``,
    ``magnitude(logmel [n, n_mels]) -> [n, n_freqs]`` (the pseudo-inverse of the filters)."""

    def __init__(self, config: MelConfig | None = None) -> None:
        from transformers.audio_utils import mel_filter_bank

        self.config = c = config or MelConfig()
        fb = mel_filter_bank(
            num_frequency_bins=c.n_freqs,
            num_mel_filters=c.n_mels,
            min_frequency=c.f_min,
            max_frequency=c.f_max,
            sampling_rate=c.sample_rate,
            norm="slaney",
            mel_scale="slaney",
        )  # [F, n_mels]
        self.filters = torch.from_numpy(np.asarray(fb, dtype=np.float32))
        self.inverse = torch.linalg.pinv(self.filters.double()).float()  # [n_mels, F]
        self.window = torch.hann_window(c.n_fft, periodic=True, dtype=torch.float32)

    def logmel(self, wave: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Log-mel of a whole waveform ``[S]`` -> float32 ``[S // hop, n_mels]``."""
        c = self.config
        x = torch.as_tensor(np.asarray(wave, dtype=np.float32)).reshape(-1)
        n = x.shape[0] // c.hop_length
        x = torch.nn.functional.pad(x, (0, c.n_fft - c.hop_length))[
            : (n - 1) * c.hop_length + c.n_fft
        ]
        if n <= 0:
            return torch.zeros(0, c.n_mels)
        frames = x.unfold(0, c.n_fft, c.hop_length) * self.window  # [n, n_fft]
        mag = torch.fft.rfft(frames, dim=-1).abs()
        return torch.log(torch.clamp(mag @ self.filters, min=c.log_floor))

    def magnitude(self, logmel: torch.Tensor) -> torch.Tensor:
        """Log-mel ``[n, n_mels]`` -> a linear magnitude spectrum ``[n, n_freqs]`` (>= 0)."""
        return torch.clamp(torch.exp(logmel.float()) @ self.inverse, min=0.0)
