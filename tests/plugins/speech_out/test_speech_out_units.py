"""The output mel, the streaming Griffin-Lim vocoder, espeak word timings, the unit codebook."""

import numpy as np
import pytest
import torch

from sa_moe.plugins.speech_out.mel import MelConfig, SynthMel
from sa_moe.plugins.speech_out.render import Render, chunk_spans, render
from sa_moe.plugins.speech_out.units import (
    UnitCodebook,
    UnitCodebookError,
    answer_texts,
    fit_kmeans,
    padded,
)
from sa_moe.plugins.speech_out.vocoder import StreamingGriffinLim

TEXT = "The capital of France is Paris."


@pytest.fixture(scope="module")
def spoken():
    return render(TEXT)


def test_mel_framing_is_whole_hops():
    m = SynthMel()
    assert m.logmel(np.zeros(16000, np.float32)).shape == (100, 80)
    assert m.logmel(np.zeros(16100, np.float32)).shape == (100, 80)
    c = MelConfig()
    assert (c.unit_rate, c.samples_per_unit, c.n_freqs) == (25.0, 640, 321)


def test_render_has_word_timings_in_order(spoken):
    assert spoken.sample_rate == 16000 and len(spoken.wave) > 16000
    words = [TEXT[c : c + n] for c, n, _ in spoken.words]
    assert words == ["The", "capital", "of", "France", "is", "Paris"]
    starts = [s for _, _, s in spoken.words]
    assert starts == sorted(starts) and starts[-1] < len(spoken.wave)


def test_chunk_spans_give_a_word_to_the_chunk_of_its_last_character():
    r = Render("ab cd ef", np.zeros(900, np.float32), ((0, 2, 0), (3, 2, 300), (6, 2, 600)))
    # chunk ends: "ab c" | "d ef": "cd" ends in chunk 2, so chunk 1 speaks only "ab"
    assert chunk_spans(r, [4, 8]) == [(0, 300), (300, 900)]
    assert chunk_spans(r, [5, 8]) == [(0, 600), (600, 900)]
    # a chunk that completes no word speaks nothing; the last takes the rest
    assert chunk_spans(r, [1, 5, 8]) == [(0, 0), (0, 600), (600, 900)]
    assert chunk_spans(r, [8]) == [(0, 900)]


def test_streaming_griffin_lim_reconstructs_speech_in_blocks(spoken):
    m, voc = SynthMel(), StreamingGriffinLim(n_iter=32)
    lm = m.logmel(spoken.wave)
    mag = m.magnitude(lm)
    st = voc.new_state()
    chunks = [voc.push(st, mag[i : i + 100]) for i in range(0, len(mag), 100)]
    assert [len(c) for c in chunks] == [
        min(100, len(mag) - i) * 160 for i in range(0, len(mag), 100)
    ]
    y = torch.cat(chunks)
    speech = lm.max(1).values > lm.max() - np.log(100.0)
    err = (m.logmel(y) - lm).abs().mean(1)[speech].mean()
    assert err < 0.2  # nats of log-mel; about 0.12 measured (README of speech_units)
    st2 = voc.new_state()  # a pure function of the pushed magnitudes and the chunking
    again = torch.cat([voc.push(st2, mag[i : i + 100]) for i in range(0, len(mag), 100)])
    assert torch.equal(y, again)


def test_kmeans_is_deterministic_and_separates_clusters():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(c, 0.1, (50, 4)) for c in (-3.0, 0.0, 3.0)])
    a, b = fit_kmeans(x, 3, iters=10, seed=0), fit_kmeans(x, 3, iters=10, seed=0)
    assert np.array_equal(a, b)
    assert sorted(np.round(a[:, 0]).tolist()) == [-3.0, 0.0, 3.0]
    with pytest.raises(UnitCodebookError, match="at least k=8"):
        fit_kmeans(x[:5], 8)


def test_shipped_codebook_quantises_a_held_out_answer(spoken):
    cb = UnitCodebook.default()
    assert cb.size == 512 and cb.centroids.shape == (512, 320)
    wave = padded(spoken.wave, 640)
    ids = cb.encode(wave)
    assert len(ids) == len(wave) // 640 and int(ids.max()) < 512
    lm = cb.mel.logmel(wave)
    rec = cb.decode(ids)
    assert rec.shape == lm.shape
    mae = (rec - lm).abs().mean()
    mean_unit = (lm.mean(0, keepdim=True) - lm).abs().mean()
    assert mae < 0.45 and mae < mean_unit / 3  # about 0.34 vs 1.6 on validation answers


def test_answer_texts_cover_the_fit_set():
    train = answer_texts("train")
    assert "Action Cancelled." in train and len(train) == len(set(train)) > 1000
    assert len(set(answer_texts("validation")) - set(train)) > 100  # the held-out answers


def test_codebook_files_round_trip(tmp_path):
    cb = UnitCodebook(torch.randn(4, 320), seed=3)
    cb.save(tmp_path / "u")
    back = UnitCodebook.load(tmp_path / "u")
    assert back.size == 4 and torch.allclose(back.centroids, cb.centroids, atol=2e-3)
    with pytest.raises(UnitCodebookError, match="regenerate"):
        UnitCodebook.load(tmp_path / "missing")
