import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from transformers.audio_utils import mel_filter_bank, spectrogram, window_function

from sa_moe.plugins.speech.features import FbankConfig, LogMelFbank, StreamingFbank


@pytest.fixture(scope="module")
def fbank() -> LogMelFbank:
    return LogMelFbank()


def test_frame_counts_are_block_exact(fbank):
    assert fbank(torch.zeros(16000)).shape == (1, 100, 80)  # 1 s block -> 100 frames
    assert fbank(torch.zeros(7680)).shape == (1, 48, 80)  # 0.48 s block -> 48 frames
    assert fbank(torch.zeros(3, 16159)).shape == (3, 100, 80)
    assert fbank(torch.zeros(16160)).shape == (1, 101, 80)
    assert FbankConfig().frames_per_second == 100


def test_matches_transformers_reference(fbank, utterance):
    """Same numbers as transformers' numpy spectrogram with Kaldi fbank settings (float64)."""
    x = np.concatenate([np.zeros(240), utterance.astype(np.float64)]) * 32768
    ref = spectrogram(
        x,
        window_function(400, "povey", periodic=False),
        frame_length=400,
        hop_length=160,
        fft_length=512,
        power=2.0,
        center=False,
        preemphasis=0.97,
        remove_dc_offset=True,
        mel_filters=mel_filter_bank(257, 80, 20, 8000, 16000, None, "kaldi", True),
        mel_floor=float(np.finfo(np.float32).eps),
        log_mel="log",
    ).T
    ours = fbank(torch.from_numpy(utterance))[0].numpy()
    assert ours.shape == ref.shape == (utterance.size // 160, 80)
    np.testing.assert_allclose(ours, ref, atol=1e-4, rtol=1e-5)


def test_tone_lands_in_its_mel_bin(fbank):
    t = torch.arange(16000) / 16000
    feats = fbank(0.5 * torch.sin(2 * torch.pi * 1000 * t))[0]
    mel_1k = 1127 * np.log(1 + 1000 / 700)
    lo, hi = 1127 * np.log(1 + 20 / 700), 1127 * np.log(1 + 8000 / 700)
    centers = lo + (hi - lo) * np.arange(1, 81) / 81
    assert abs(int(feats[10:].mean(0).argmax()) - int(np.abs(centers - mel_1k).argmin())) <= 1


@pytest.mark.parametrize(
    "cuts",
    [[16000] * 4, [7680] * 8, [1, 159, 160, 161, 399, 400, 401, 7680, 30000], [5000, 3, 11000, 37]],
)
def test_streaming_equals_whole_exactly(fbank, cuts):
    torch.manual_seed(len(cuts))
    wave = torch.randn(2, sum(cuts)) * 0.1
    whole = fbank(wave)
    stream = StreamingFbank(fbank)
    parts, i = [], 0
    for n in cuts:
        parts.append(stream.push(wave[:, i : i + n]))
        i += n
    streamed = torch.cat(parts, dim=1)
    assert streamed.shape == whole.shape
    assert torch.equal(streamed, whole)  # bit-exact, not just close


def test_stream_frames_per_block_and_reset(fbank, utterance):
    stream = StreamingFbank(fbank)
    x = torch.from_numpy(utterance[:32000])
    assert stream.push(x[:16000]).shape == (1, 100, 80)
    assert stream.push(x[16000:]).shape == (1, 100, 80)
    stream.reset()
    assert torch.equal(stream.push(x[:16000]), fbank(x[:16000]))
    with pytest.raises(ValueError, match="batch size changed from 1 to 2"):
        stream.push(torch.zeros(2, 160))


_FBANK = LogMelFbank()


@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=2000), min_size=1, max_size=12))
def test_streaming_equals_whole_for_any_cuts(cuts):
    fbank = _FBANK
    wave = (
        torch.from_numpy(
            np.random.default_rng(sum(cuts)).standard_normal(sum(cuts) + 1).astype(np.float32)
        )
        * 0.1
    )
    stream = StreamingFbank(fbank)
    parts, i = [], 0
    for n in [*cuts, 1]:
        parts.append(stream.push(wave[i : i + n]))
        i += n
    assert torch.equal(torch.cat(parts, dim=1), fbank(wave))
