import numpy as np
import pytest
import soundfile as sf
import torch

from sa_moe.plugins.speech.audio import (
    AudioError,
    block_samples,
    check_audio,
    chunk_blocks,
    read_wav,
    resample,
    write_wav,
)


def tone(
    seconds: float = 1.0, freq: float = 440.0, sr: int = 16000, amp: float = 0.5
) -> np.ndarray:
    t = np.arange(int(seconds * sr)) / sr
    return (amp * np.sin(2 * np.pi * freq * t)).astype(np.float32)


@pytest.mark.parametrize(
    ("audio", "rate", "pattern"),
    [
        (
            np.array([0.1, np.nan, 0.2], np.float32),
            16000,
            r"1 non-finite samples \(first at index 1: nan\).*nan_to_num",
        ),
        (
            np.array([0.1, 0.2, np.inf], np.float32),
            16000,
            r"non-finite samples \(first at index 2: inf\)",
        ),
        (np.zeros(0, np.float32), 16000, r"is empty \(0 samples\)"),
        (
            np.zeros(16000, np.float32),
            16000,
            r"is silent \(peak-to-peak amplitude 0 .*allow_silence=True",
        ),
        (np.full(16000, 0.3, np.float32), 16000, r"is silent .*constant or clipped-to-silence"),
        (np.full(16000, 1e-6, np.float32) * np.sign(np.random.randn(16000)), 16000, r"is silent"),
        (
            np.zeros((16000, 2), np.float32) + 0.1,
            16000,
            r"shape \(16000, 2\).*audio\.mean\(axis=-1\)",
        ),
        (np.zeros((1, 16000), np.float32) + 0.1, 16000, r"shape \(1, 16000\); expected mono"),
        (tone(), 44100, r"at 44100 Hz; expected 16000 Hz.*resample\(audio, 44100, 16000\)"),
        (tone() * 3, 16000, r"peak amplitude 1\.5.*\[-1, 1\].*32768"),
        ((tone() * 32767).astype(np.int16), 16000, r"integer dtype int16.*/ 32768"),
    ],
)
def test_bad_audio_raises_clear_errors(audio, rate, pattern):
    with pytest.raises(AudioError, match=pattern):
        check_audio(audio, rate)


def test_good_audio_and_allowed_silence():
    check_audio(tone(), 16000)
    check_audio(torch.from_numpy(tone()), 16000)
    check_audio(np.zeros(7680, np.float32), 16000, allow_silence=True)
    with pytest.raises(AudioError, match="non-finite"):  # silence allowed, NaN never
        check_audio(np.full(10, np.nan, np.float32), 16000, allow_silence=True)


@pytest.mark.parametrize("seconds", [1.0, 0.48])
@pytest.mark.parametrize("length", [1, 7679, 7680, 7681, 15999, 16000, 16001, 3 * 16000 + 5])
def test_chunk_blocks_exact(seconds, length):
    n = block_samples(seconds)
    assert n == {1.0: 16000, 0.48: 7680}[seconds]
    x = torch.rand(length) * 0.5 + 0.1  # never exactly zero
    blocks = chunk_blocks(x, seconds)
    n_blocks = -(-length // n)
    assert blocks.shape == (n_blocks, n)
    flat = blocks.reshape(-1)
    assert torch.equal(flat[:length], x)  # every sample kept, in order
    assert torch.count_nonzero(flat[length:]) == 0  # the last partial block padded with silence
    dropped = chunk_blocks(x, seconds, pad="drop")
    assert dropped.shape == (length // n, n)
    assert torch.equal(dropped.reshape(-1), x[: dropped.numel()])


def test_block_and_padding_errors():
    with pytest.raises(AudioError, match=r"0\.33333 s is 5333\.28 samples at 16000 Hz"):
        block_samples(0.33333)
    with pytest.raises(AudioError, match="pad='edge' is not a padding rule"):
        chunk_blocks(torch.ones(10) * 0.1, 1.0, pad="edge")
    with pytest.raises(AudioError, match="mono audio"):
        chunk_blocks(torch.ones(2, 10) * 0.1, 1.0)


def test_resample_preserves_frequency_and_duration():
    x = tone(2.0, 1000.0, sr=22050)
    y = resample(x, 22050, 16000)
    assert y.dtype == np.float32 and abs(y.size - 32000) <= 1
    spec = np.abs(np.fft.rfft(y))
    peak = np.fft.rfftfreq(y.size, 1 / 16000)[spec.argmax()]
    assert abs(peak - 1000.0) < 1.0
    assert abs(np.abs(y[1000:-1000]).max() - 0.5) < 0.01  # amplitude preserved in the passband
    with pytest.raises(AudioError, match="positive"):
        resample(x, 0, 16000)


def test_wav_roundtrip_and_checks(tmp_path):
    x = tone(0.5)
    path = tmp_path / "a.wav"
    write_wav(path, x)
    y = read_wav(path)
    assert y.shape == x.shape and np.abs(y - x).max() < 1.0 / 32768 + 1e-7  # 16-bit PCM
    # a 44.1 kHz file comes back at 16 kHz
    sf.write(tmp_path / "b.wav", tone(1.0, 440.0, sr=44100), 44100)
    assert abs(read_wav(tmp_path / "b.wav").size - 16000) <= 1
    sf.write(tmp_path / "c.wav", np.stack([tone(), tone()], axis=1), 16000)
    with pytest.raises(AudioError, match=r"c\.wav has 2 channels; expected mono"):
        read_wav(tmp_path / "c.wav")
    with pytest.raises(AudioError, match="non-finite"):
        write_wav(tmp_path / "d.wav", np.array([np.nan, 0.1], np.float32))
