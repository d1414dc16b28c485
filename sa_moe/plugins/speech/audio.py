"""Audio I/O, input checks, resampling and exact time-block chunking for 16 kHz speech.

Everything downstream (features, encoders, the speech expert) assumes mono float32 audio at
16 kHz in [-1, 1]. The checks here turn the usual silent failures (a stereo file, 44.1 kHz audio,
NaNs from a broken resampler, an all-zero buffer from a muted microphone) into errors that name
the value and the fix.
"""

from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import torch

from sa_moe.errors import SaMoeError

SAMPLE_RATE = 16_000
"""The sample rate every speech component of sa_moe works at (Hz)."""

SILENCE_PEAK = 1e-4
"""Peak absolute amplitude below which a waveform counts as silence (about -80 dBFS)."""


class AudioError(SaMoeError, ValueError):
    """Audio that the speech pipeline cannot use; the message names the value and the fix."""


def _as_numpy(audio: np.ndarray | torch.Tensor) -> np.ndarray:
    if isinstance(audio, torch.Tensor):
        return audio.detach().cpu().numpy()
    return np.asarray(audio)


def check_audio(
    audio: np.ndarray | torch.Tensor,
    sample_rate: int = SAMPLE_RATE,
    *,
    expected_rate: int = SAMPLE_RATE,
    allow_silence: bool = False,
    name: str = "audio",
) -> None:
    """Raise `AudioError` unless `audio` is a usable mono waveform at `expected_rate`.

    Args:
        audio: waveform `[samples]` (mono). `[samples, 1]` or `[1, samples]` is rejected too:
            squeeze it explicitly so a stereo file is never mistaken for mono.
        sample_rate: the rate `audio` was recorded at.
        expected_rate: the rate the caller needs.
        allow_silence: accept an all-zero (or below `SILENCE_PEAK`) waveform, e.g. the silent
            blocks of a duplex stream; utterances given to the encoder as speech must not be.
        name: what to call the waveform in the message.
    """
    x = _as_numpy(audio)
    if x.dtype.kind not in "fiu":
        raise AudioError(f"{name} has dtype {x.dtype}; pass a real-valued float waveform")
    if x.ndim != 1:
        raise AudioError(
            f"{name} has shape {tuple(x.shape)}; expected mono audio of shape [samples]. "
            "Mix the channels down first (e.g. audio.mean(axis=-1) for [samples, channels])"
        )
    if x.size == 0:
        raise AudioError(f"{name} is empty (0 samples); pass at least one sample of audio")
    if sample_rate != expected_rate:
        raise AudioError(
            f"{name} is at {sample_rate} Hz; expected {expected_rate} Hz. "
            f"Resample it with sa_moe.plugins.speech.audio.resample(audio, {sample_rate}, {expected_rate})"
        )
    if x.dtype.kind == "f":
        finite = np.isfinite(x)
        if not finite.all():
            bad = int(np.flatnonzero(~finite)[0])
            raise AudioError(
                f"{name} contains {int((~finite).sum())} non-finite samples (first at index {bad}: "
                f"{x[bad]}); fix the source or replace them, e.g. np.nan_to_num(audio)"
            )
        peak = float(np.abs(x).max())
        if peak > 1.0 + 1e-6:
            raise AudioError(
                f"{name} has peak amplitude {peak:.4g}; float audio must lie in [-1, 1]. "
                "Divide int16 audio by 32768 (or normalise by the peak)"
            )
    else:
        raise AudioError(
            f"{name} has integer dtype {x.dtype}; convert it to float in [-1, 1], "
            "e.g. audio.astype(np.float32) / 32768 for int16"
        )
    span = float(x.max() - x.min())
    if not allow_silence and span < SILENCE_PEAK:
        raise AudioError(
            f"{name} is silent (peak-to-peak amplitude {span:.3g} < {SILENCE_PEAK}, peak {peak:.3g}): "
            "an all-zero, constant or clipped-to-silence recording. Check the microphone/gain, or "
            "pass allow_silence=True for blocks that are meant to be silent"
        )


def resample(
    audio: np.ndarray | torch.Tensor, orig_rate: int, new_rate: int = SAMPLE_RATE
) -> np.ndarray:
    """Polyphase resampling (`scipy.signal.resample_poly`) of a mono waveform `[samples]`.

    Returns float32 `[round(samples * new_rate / orig_rate)]` (up to the filter's rounding).
    """
    from scipy.signal import resample_poly

    if orig_rate <= 0 or new_rate <= 0:
        raise AudioError(f"sample rates must be positive, got {orig_rate} -> {new_rate}")
    x = _as_numpy(audio).astype(np.float64, copy=False)
    if x.ndim != 1:
        raise AudioError(f"resample expects mono audio [samples], got shape {tuple(x.shape)}")
    if orig_rate == new_rate:
        return x.astype(np.float32)
    ratio = Fraction(new_rate, orig_rate)
    y = resample_poly(x, ratio.numerator, ratio.denominator)
    return y.astype(np.float32)


def read_wav(path: str | Path, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """Read a mono WAV/FLAC file with `soundfile`, resampled to `sample_rate`; float32 `[samples]`.

    A multi-channel file is an error (the speech expert hears one voice); mix it down yourself.
    """
    import soundfile as sf

    if not Path(path).is_file():
        raise AudioError(
            f"{path} does not exist (or is not a file); give the path of a WAV/FLAC file"
        )
    try:
        data, rate = sf.read(str(path), dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, TypeError) as err:
        raise AudioError(
            f"{path} is not a readable audio file ({err}); give a WAV/FLAC recording, or "
            "convert it first (e.g. ffmpeg -i IN -ac 1 -ar 16000 OUT.wav)"
        ) from None
    if data.shape[1] != 1:
        raise AudioError(
            f"{path} has {data.shape[1]} channels; expected mono. Mix it down, e.g. "
            "soundfile.read(path)[0].mean(axis=1), and write it back"
        )
    x = data[:, 0]
    if rate != sample_rate:
        x = resample(x, rate, sample_rate)
    check_audio(x, sample_rate, expected_rate=sample_rate, allow_silence=True, name=str(path))
    return x


def write_wav(
    path: str | Path, audio: np.ndarray | torch.Tensor, sample_rate: int = SAMPLE_RATE
) -> None:
    """Write a mono float waveform `[samples]` in [-1, 1] as 16-bit PCM WAV."""
    import soundfile as sf

    x = _as_numpy(audio)
    check_audio(x, sample_rate, expected_rate=sample_rate, allow_silence=True, name=str(path))
    sf.write(str(path), x.astype(np.float32), sample_rate, subtype="PCM_16")


def block_samples(block_seconds: float, sample_rate: int = SAMPLE_RATE) -> int:
    """Exact number of samples in one time block (1 s -> 16000, 0.48 s -> 7680 at 16 kHz)."""
    n = Fraction(str(block_seconds)) * sample_rate
    if block_seconds <= 0 or n.denominator != 1:
        raise AudioError(
            f"a block of {block_seconds} s is {float(n)} samples at {sample_rate} Hz; choose a "
            "duration that is a whole number of samples"
        )
    return int(n)


def chunk_blocks(
    audio: np.ndarray | torch.Tensor,
    block_seconds: float,
    *,
    pad: str = "zeros",
    sample_rate: int = SAMPLE_RATE,
) -> torch.Tensor:
    """Cut a mono stream `[samples]` into time blocks `[n_blocks, block_samples]` (float32).

    `n_blocks = ceil(samples / block_samples)`. The last partial block follows the layout's rule:
    `pad="zeros"` (the default, what a duplex stream delivers: the rest of the block is silence)
    pads it with zeros to a full block; `pad="drop"` drops it.
    """
    x = torch.as_tensor(_as_numpy(audio), dtype=torch.float32)
    if x.ndim != 1:
        raise AudioError(f"chunk_blocks expects mono audio [samples], got shape {tuple(x.shape)}")
    n = block_samples(block_seconds, sample_rate)
    if pad == "zeros":
        n_blocks = math.ceil(x.numel() / n)
        x = torch.nn.functional.pad(x, (0, n_blocks * n - x.numel()))
    elif pad == "drop":
        n_blocks = x.numel() // n
        x = x[: n_blocks * n]
    else:
        raise AudioError(f"pad={pad!r} is not a padding rule; use 'zeros' or 'drop'")
    return x.reshape(n_blocks, n)
