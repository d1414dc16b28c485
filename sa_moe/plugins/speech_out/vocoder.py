"""A streaming Griffin-Lim vocoder in plain ``torch.fft`` (no download, no training).

Frames follow ``mel.py``: frame ``k`` covers samples ``[k h, k h + n_fft)``; with ``n_fft = 4 h``
sample ``s`` is the overlap-add of frames ``floor(s / h) - 3 .. floor(s / h)``, so once frames
``0..b-1`` exist, samples ``[0, b h)`` are final. Each ``push(magnitudes [n, F])`` therefore runs
Griffin-Lim over the new frames with the last ``n_fft / h - 1`` frames of the previous call as a
*fixed* left context (their complex values as that call ended), and returns exactly ``n h`` new
samples: the whole stream is one overlap-add of frames that are each final once pushed, so chunk
boundaries add no discontinuity. New phases start from the previous frame's phase advanced by each
bin's frequency (phase-vocoder style), which converges faster than random phases and keeps the
result a pure function of the pushed magnitudes and the chunking.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .mel import MelConfig


@dataclass
class GriffinLimState:
    """The vocoder's streaming state: the complex spectra ``[context, F]`` of the last frames."""

    context: torch.Tensor


class StreamingGriffinLim:
    """Magnitudes ``[n, n_freqs]`` -> ``n * hop`` samples per ``push`` (``n_iter`` iterations)."""

    def __init__(self, config: MelConfig | None = None, n_iter: int = 32, momentum: float = 0.99):
        self.config = c = config or MelConfig()
        if c.n_fft % c.hop_length:
            raise ValueError(f"n_fft {c.n_fft} must be a multiple of hop {c.hop_length}")
        self.n_iter, self.momentum = int(n_iter), float(momentum)
        self.ctx = c.n_fft // c.hop_length - 1
        self.window = torch.hann_window(c.n_fft, periodic=True, dtype=torch.float32)
        k = torch.arange(c.n_freqs, dtype=torch.float32)
        self.advance = 2 * torch.pi * k * c.hop_length / c.n_fft  # phase advance per hop [F]

    def new_state(self) -> GriffinLimState:
        """A stream's start: silence as the left context."""
        return GriffinLimState(torch.zeros(self.ctx, self.config.n_freqs, dtype=torch.complex64))

    def _ola(self, spec: torch.Tensor) -> torch.Tensor:
        """Complex frames ``[m, F]`` -> windowed overlap-add ``[(m - 1) h + n_fft]``, normalised
        by the window envelope of those frames (``n_fft = r h``: r shifted adds of hop blocks)."""
        c = self.config
        h, r = c.hop_length, c.n_fft // c.hop_length
        frames = (torch.fft.irfft(spec, n=c.n_fft, dim=-1) * self.window).view(-1, r, h)
        m = frames.shape[0]
        sig = frames.new_zeros(m + r - 1, h)
        env = frames.new_zeros(m + r - 1, h)
        w2 = (self.window**2).view(r, h)
        for j in range(r):
            sig[j : j + m] += frames[:, j]
            env[j : j + m] += w2[j]
        return (sig / env.clamp(min=1e-3)).reshape(-1)

    def _stft(self, sig: torch.Tensor, first: int, n: int) -> torch.Tensor:
        """Complex spectra ``[n, F]`` of frames ``first..first + n - 1`` of ``sig``."""
        c = self.config
        seg = sig[first * c.hop_length : (first + n - 1) * c.hop_length + c.n_fft]
        return torch.fft.rfft(seg.unfold(0, c.n_fft, c.hop_length) * self.window, dim=-1)

    def push(self, state: GriffinLimState, mag: torch.Tensor) -> torch.Tensor:
        """Vocode ``mag`` ``[n, n_freqs]`` (frames after those pushed so far); returns float32
        ``[n * hop]`` samples and advances ``state``."""
        c = self.config
        n = int(mag.shape[0])
        if n == 0:
            return torch.zeros(0)
        mag = mag.float()
        last = state.context[-1]
        phase = torch.angle(last)[None] + self.advance[None] * torch.arange(1, n + 1)[:, None]
        x = torch.polar(mag, phase)
        prev = x
        for _ in range(self.n_iter):  # fast Griffin-Lim (Perraudin et al. 2013), context fixed
            sig = self._ola(torch.cat([state.context, x]))
            y = self._stft(sig, self.ctx, n)
            proj = torch.polar(mag, torch.angle(y))
            x = proj + self.momentum * (proj - prev)
            prev = proj
        x = prev
        sig = self._ola(torch.cat([state.context, x]))
        out = sig[self.ctx * c.hop_length : (self.ctx + n) * c.hop_length]
        state.context = torch.cat([state.context, x])[-self.ctx :].clone()
        return out.clone()
