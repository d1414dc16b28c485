import numpy as np
import pytest
import torch

from sa_moe.plugins.action import (
    FastActionTokenizer,
    FastVocabMapping,
    NormalizerError,
    QuantileNormalizer,
    VocabMappingError,
)


def raw_actions(n: int = 2000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = rng.normal(0.0, [0.01, 0.02, 0.03, 0.1, 0.1, 0.2, 1.0], size=(n, 7))
    a[:, 6] = np.where(rng.random(n) > 0.5, 1.0, -1.0)  # gripper
    return a


def test_quantile_stats_and_round_trip():
    a = raw_actions()
    norm = QuantileNormalizer.fit(a)
    np.testing.assert_allclose(norm.q01, np.quantile(a, 0.01, axis=0))
    np.testing.assert_allclose(norm.q99, np.quantile(a, 0.99, axis=0))
    n = norm.normalize(a)
    assert n.min() >= -1.0 and n.max() <= 1.0
    inside = np.all((a >= norm.q01) & (a <= norm.q99), axis=1)
    assert inside.mean() > 0.85  # 6 continuous dims, 2% outside each
    np.testing.assert_allclose(norm.unnormalize(n)[inside], a[inside], atol=1e-12)
    # the paper's formula, written out
    np.testing.assert_allclose(
        norm.unnormalize(n), 0.5 * (n + 1) * (norm.q99 - norm.q01) + norm.q01
    )


def test_gripper_binarisation():
    norm = QuantileNormalizer.fit(raw_actions(), gripper_dim=6, binarize_gripper=True)
    a = np.zeros((3, 7))
    a[:, 6] = [-0.2, 0.0, 0.3]
    out = norm.unnormalize(a)
    assert out[:, 6].tolist() == [-1.0, -1.0, 1.0]


def test_constant_dimension_maps_to_zero():
    a = raw_actions()
    a[:, 2] = 0.5
    norm = QuantileNormalizer.fit(a)
    assert np.all(norm.normalize(a)[:, 2] == 0.0)
    assert np.allclose(norm.unnormalize(norm.normalize(a))[:, 2], 0.5)


def test_normalizer_errors_and_persistence(tmp_path):
    norm = QuantileNormalizer.fit(raw_actions(), gripper_dim=6, binarize_gripper=True)
    with pytest.raises(NormalizerError, match=r"\[\.\.\., 7\]"):
        norm.normalize(np.zeros((4, 6)))
    with pytest.raises(NormalizerError, match="gripper_dim"):
        QuantileNormalizer(np.zeros(7), np.ones(7), binarize_gripper=True)
    with pytest.raises(NormalizerError, match="q99 < q01"):
        QuantileNormalizer(np.ones(3), np.zeros(3))
    norm.save(tmp_path)
    back = QuantileNormalizer.load(tmp_path)
    assert back.to_dict() == norm.to_dict()


def test_normalise_then_fast_then_unnormalise():
    raw = np.cumsum(raw_actions(400)[:, :6] * 0.1, axis=0)  # smooth-ish positions
    norm = QuantileNormalizer.fit(raw)
    chunks = np.stack([norm.normalize(raw[i : i + 10]) for i in range(0, 390)])
    tok = FastActionTokenizer.fit(chunks, scale=50, vocab_size=1024, normalizer=norm)
    starts = [
        i
        for i in range(390)
        if np.all((raw[i : i + 10] >= norm.q01) & (raw[i : i + 10] <= norm.q99))
    ]
    assert len(starts) > 100
    x = raw[starts[len(starts) // 2] :][:10]
    y = tok.decode_actions(tok.encode(norm.normalize(x)))
    bound = 0.5 * np.sqrt(10) / 50 * 0.5 * (norm.q99 - norm.q01)  # rounding bound, raw units
    assert np.all(np.linalg.norm(y - x, axis=0) <= bound + 1e-12)


def test_ellsa_mapping_last_id_minus():
    # UniVLA/ELLSA: FAST+ (2048 ids) just below the pad id, reversed.
    pad_id = 184621
    m = FastVocabMapping.last_id_minus(pad_id - 1, 2048, expert_vocab_size=pad_id + 1)
    assert m.to_expert(0) == pad_id - 1
    assert m.to_expert(2047) == pad_id - 2048
    assert m.allowed_ids[0] == pad_id - 2048 and m.allowed_ids[-1] == pad_id - 1
    assert len(m.allowed_ids) == 2048
    ids = np.array([0, 5, 2047])
    np.testing.assert_array_equal(m.to_fast(m.to_expert(ids)), ids)
    assert m.to_expert([1, 2]) == [pad_id - 2, pad_id - 3]


def test_below_and_last_k_mappings():
    m = FastVocabMapping.below(1000, 100)
    assert (m.first_id, m.last_id) == (900, 999)
    assert m.to_expert(0) == 900 and m.to_fast(999) == 99
    k = FastVocabMapping.last_k(5000, 1024)
    assert k.allowed_ids.tolist() == list(range(3976, 5000))
    t = torch.tensor([[0, 1023]])
    out = k.to_expert(t)
    assert isinstance(out, torch.Tensor) and out.tolist() == [[3976, 4999]]
    assert 3976 in k and 3975 not in k
    cfg = FastVocabMapping.from_config("last_id_minus", 1024, last_id=4999, expert_vocab_size=5000)
    assert cfg.to_expert(0) == 4999 and cfg.allowed_ids.tolist() == k.allowed_ids.tolist()


def test_mapping_errors_name_the_id():
    m = FastVocabMapping.below(1000, 100)
    with pytest.raises(VocabMappingError, match="expert id 899 is not a FAST id"):
        m.to_fast([950, 899])
    with pytest.raises(VocabMappingError, match="FAST id 100 is outside"):
        m.to_expert(100)
    with pytest.raises(VocabMappingError, match="exceed the expert's vocabulary of 500"):
        FastVocabMapping.below(1000, 100, expert_vocab_size=500)
    with pytest.raises(VocabMappingError, match="< 0"):
        FastVocabMapping.last_id_minus(10, 100)
    with pytest.raises(VocabMappingError, match="last_id_minus, below, last_k"):
        FastVocabMapping.from_config("top", 10)
