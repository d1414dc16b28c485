"""WAV files of an episode's speech (16-bit PCM through the standard library's ``wave``)."""

from __future__ import annotations

import wave
from pathlib import Path

import numpy as np

DIALOGUE_RATE = 16_000


def write_wav(path: str | Path, audio: np.ndarray, sample_rate: int) -> Path:
    """Write float ``audio`` ``[samples]`` (mono) or ``[channels, samples]`` in [-1, 1] as 16-bit
    PCM; returns the path."""
    a = np.asarray(audio, dtype=np.float32)
    a = a[None] if a.ndim == 1 else a
    pcm = (np.clip(a, -1.0, 1.0) * 32767.0).round().astype("<i2").T  # [samples, channels]
    p = Path(path)
    with wave.open(str(p), "wb") as f:
        f.setnchannels(a.shape[0])
        f.setsampwidth(2)
        f.setframerate(int(sample_rate))
        f.writeframes(np.ascontiguousarray(pcm).tobytes())
    return p


def read_wav(path: str | Path) -> tuple[np.ndarray, int]:
    """A 16-bit PCM WAV -> (float32 ``[channels, samples]``, sample rate)."""
    with wave.open(str(path), "rb") as f:
        n, ch, rate = f.getnframes(), f.getnchannels(), f.getframerate()
        pcm = np.frombuffer(f.readframes(n), dtype="<i2").reshape(-1, ch).T
    return pcm.astype(np.float32) / 32767.0, rate


def dialogue(user: np.ndarray, model: np.ndarray | None, model_rate: int) -> np.ndarray:
    """16 kHz stereo ``[2, n]``: the user left, the model (resampled) right, as long as the
    longer (no model: silence on the right)."""
    m = np.zeros(0, np.float32) if model is None else np.asarray(model, dtype=np.float32)
    if model_rate != DIALOGUE_RATE and len(m):
        from sa_moe.plugins.speech.audio import resample

        m = resample(m, model_rate, DIALOGUE_RATE)
    u = np.asarray(user, dtype=np.float32)
    n = max(len(u), len(m))
    stereo = np.zeros((2, n), dtype=np.float32)
    stereo[0, : len(u)], stereo[1, : len(m)] = u, m
    return stereo


def write_dialogue(
    out_dir: str | Path, user: np.ndarray, model: np.ndarray, model_rate: int
) -> dict[str, Path]:
    """``speech_out.wav`` (the model's voice at its rate) and ``episode.wav`` (16 kHz stereo: the
    user left, the model right, as long as the longer) in ``out_dir``; returns their paths."""
    out = Path(out_dir)
    paths = {"speech": write_wav(out / "speech_out.wav", model, model_rate)}
    paths["dialogue"] = write_wav(
        out / "episode.wav", dialogue(user, model, model_rate), DIALOGUE_RATE
    )
    return paths
