import json

import numpy as np
import pytest
import scipy.fft
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from tokenizers import Tokenizer, models

from sa_moe.plugins.action import (
    FastActionTokenizer,
    FastDecodeError,
    FastTokenizerError,
    QuantileNormalizer,
    action_chunks,
)
from sa_moe.plugins.action.fast import FastRepairWarning

T, D, SCALE = 10, 7, 10


def smooth_chunks(n: int, seed: int = 0, T: int = T, D: int = D) -> np.ndarray:
    """Offsets plus slow sinusoids (at most one period per chunk), inside [-1, 1]: [n, T, D]."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, T)[None, :, None]
    a = rng.uniform(-0.5, 0.5, (n, 1, D))
    b = rng.uniform(-0.4, 0.4, (n, 1, D))
    f = rng.uniform(0.1, 1.0, (n, 1, D))
    p = rng.uniform(0.0, 2 * np.pi, (n, 1, D))
    return a + b * np.sin(2 * np.pi * f * t + p)


@pytest.fixture(scope="module")
def tok() -> FastActionTokenizer:
    return FastActionTokenizer.fit(smooth_chunks(2000), scale=SCALE, vocab_size=1024)


def test_fit_records_range_and_shape(tok):
    coeffs = np.concatenate(
        [np.around(scipy.fft.dct(c, axis=0, norm="ortho") * SCALE) for c in smooth_chunks(2000)]
    )
    assert tok.min_token == int(coeffs.min())
    assert tok.max_token == int(coeffs.max())
    assert (tok.time_horizon, tok.action_dim) == (T, D)
    assert tok.alphabet_size <= tok.vocab_size == 1024


def test_coefficients_are_frequency_major(tok):
    x = smooth_chunks(1, seed=3)[0]
    c = tok.coefficients(x)
    expect = np.around(scipy.fft.dct(x, axis=0, norm="ortho") * SCALE)
    # row-major flatten of [T, D]: the first D entries are frequency 0 of every dimension
    np.testing.assert_array_equal(c[:D], expect[0])
    np.testing.assert_array_equal(c, expect.reshape(-1))


def test_round_trip_within_rounding_bound(tok):
    chunks = smooth_chunks(300, seed=1)
    bound = 0.5 * np.sqrt(T) / SCALE
    worst = 0.0
    for x in chunks:
        c = tok.coefficients(x)
        assert tok.min_token <= c.min() and c.max() <= tok.max_token  # no clipping in this test
        y = tok.decode(tok.encode(x), time_horizon=T, action_dim=D)
        err = np.linalg.norm(y - x, axis=0)  # per-dimension L2 over time
        worst = max(worst, float(err.max()))
    assert worst <= bound
    assert worst > 0.0  # rounding does lose something


def test_smooth_chunk_compresses(tok):
    lengths = [len(tok.encode(x)) for x in smooth_chunks(200, seed=2)]
    assert np.mean(lengths) < 25  # 70 coefficients -> ~14 tokens
    assert max(lengths) < 35


def test_save_load_identical(tok, tmp_path):
    norm = QuantileNormalizer.fit(np.random.default_rng(0).normal(size=(500, D)), gripper_dim=6)
    tok.normalizer = norm
    tok.save_pretrained(tmp_path)
    tok.normalizer = None
    loaded = FastActionTokenizer.from_pretrained(tmp_path)
    chunks = smooth_chunks(50, seed=4)
    assert [loaded.encode(x) for x in chunks] == [tok.encode(x) for x in chunks]
    ids = tok.encode(chunks[0])
    np.testing.assert_array_equal(loaded.decode(ids), tok.decode(ids))
    assert loaded.normalizer is not None
    np.testing.assert_array_equal(loaded.normalizer.q99, norm.q99)
    assert json.loads((tmp_path / "fast_config.json").read_text())["scale"] == SCALE


def test_from_pretrained_missing_dir_names_the_files(tmp_path):
    with pytest.raises(FastTokenizerError, match="fast_config.json"):
        FastActionTokenizer.from_pretrained(tmp_path)


def test_strict_rejects_and_relaxed_repairs(tok):
    ids = tok.encode(smooth_chunks(1, seed=5)[0])
    # too few coefficients
    res = tok.try_decode(ids[:-1], T, D, strict=True)
    assert not res.ok and "coefficients" in res.reason
    with pytest.raises(FastDecodeError, match="strict=False"):
        tok.decode(ids[:-1], T, D, strict=True)
    relaxed = tok.try_decode(ids[:-1], T, D, strict=False)
    assert relaxed.ok and "zero-padded" in relaxed.reason and relaxed.actions.shape == (T, D)
    # ids outside the vocabulary
    res = tok.try_decode([*ids, tok.vocab_size], T, D, strict=True)
    assert not res.ok and str(tok.vocab_size) in res.reason
    with pytest.warns(FastRepairWarning, match=r"dropped 2 id\(s\) outside \[0, "):
        relaxed = tok.decode([*ids, tok.vocab_size, -1], T, D)
    np.testing.assert_array_equal(relaxed, tok.decode(ids, T, D))
    # too many coefficients: truncated to the first T*D, and said
    with pytest.warns(FastRepairWarning, match="truncated"):
        assert tok.decode(ids + ids, T, D).shape == (T, D)
    with pytest.warns(FastRepairWarning, match="zero-padded 0 coefficients"):
        assert not tok.decode([], T, D).any()  # empty ids: a zero chunk, never silently
    assert tok.try_decode([], T, D, strict=False).actions.tolist() == np.zeros((T, D)).tolist()


def test_out_of_range_code_points_are_guarded(tok):
    """A vocabulary entry holding U+FFFD (what a byte-level decode produces) never explodes."""
    vocab = dict(tok.bpe.get_vocab())
    fffd = vocab["\ufffd"] = len(vocab)
    bad = FastActionTokenizer(
        Tokenizer(models.BPE(vocab=vocab, merges=[])),
        scale=tok.scale,
        min_token=tok.min_token,
        max_token=tok.max_token,
        time_horizon=T,
        action_dim=D,
    )
    ids = [fffd] * (T * D)
    res = bad.try_decode(ids, strict=True)
    assert not res.ok and "65533" in res.reason
    relaxed = bad.try_decode(ids, strict=False)
    assert "clipped" in relaxed.reason
    assert np.all(np.isfinite(relaxed.actions)) and np.abs(relaxed.actions).max() <= 1.0


def test_encode_clips_or_raises_outside_fitted_range(tok):
    x = np.full((T, D), 5.0)  # not normalised: frequency 0 is 5*sqrt(10)*10 = 158
    with pytest.raises(FastTokenizerError, match="exceeds the fitted"):
        tok.encode(x, clip=False)
    y = tok.decode(tok.encode(x), T, D)
    assert np.abs(y).max() <= 1.0


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((3, T, D)), "encode_batch"),
        (np.zeros((T, 6)), "D=6"),
        (np.full((T, D), np.nan), "NaN"),
    ],
)
def test_encode_rejects_bad_chunks(tok, bad, match):
    with pytest.raises(FastTokenizerError, match=match):
        tok.encode(bad)


def test_fit_rejects_too_small_vocab():
    with pytest.raises(FastTokenizerError, match="raise vocab_size"):
        FastActionTokenizer.fit(smooth_chunks(100), scale=100, vocab_size=64)


def test_action_chunks_sliding_windows():
    traj = np.arange(24, dtype=float).reshape(12, 2)
    c = action_chunks(traj, 10)
    assert c.shape == (3, 10, 2)
    np.testing.assert_array_equal(c[2], traj[2:12])
    with pytest.raises(FastTokenizerError, match="horizon"):
        action_chunks(traj, 13)


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    ids=st.lists(st.integers(min_value=-5, max_value=1100), max_size=120),
    strict=st.booleans(),
)
def test_random_ids_always_decode_finite_and_in_range(tok, ids, strict):
    res = tok.try_decode(ids, T, D, strict=strict)
    if strict and not res.ok:
        assert res.reason
        return
    assert res.actions.shape == (T, D)
    assert np.all(np.isfinite(res.actions))
    assert res.actions.min() >= -1.0 and res.actions.max() <= 1.0


@settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(x=arrays(np.float64, (T, D), elements=st.floats(-1.0, 1.0)))
def test_any_chunk_in_range_encodes_to_strictly_valid_ids(tok, x):
    ids = tok.encode(x)
    assert all(0 <= i < tok.vocab_size for i in ids)
    res = tok.try_decode(ids, T, D, strict=True)
    assert res.ok
    c = tok.coefficients(x)
    if tok.min_token <= c.min() and c.max() <= tok.max_token:
        assert np.linalg.norm(res.actions - x, axis=0).max() <= 0.5 * np.sqrt(T) / SCALE + 1e-9
