"""The tokenized cache (sa_moe.data.cache): the same timelines as the uncached path, fingerprints
that refuse other frozen parts by name, resumable and deterministic builds."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch

from sa_moe.data.cache import TokenCache, TokenCacheError, cache_fingerprints
from sa_moe.data.timeline import episode_timeline, training_example
from tests.data.test_timeline import speech_only_episode, system, tabletop, tabletop_episode


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def assert_same(a, b) -> None:
    """Ids equal, embeddings allclose at 1e-6, same flags, prompt and blocks."""
    assert a.prompt_ids == b.prompt_ids and a.num_blocks == b.num_blocks
    assert {**a.meta, "key": None} == {**b.meta, "key": None}
    for k, (x, y) in enumerate(zip(a.blocks, b.blocks, strict=True)):
        assert x.flags == y.flags and x.content.keys() == y.content.keys(), k
        for name, u in x.content.items():
            v = y.content[name]
            if isinstance(u, torch.Tensor):
                torch.testing.assert_close(u, v, atol=1e-6, rtol=0)
            else:
                assert u == v, (k, name)


def episodes():
    """(key, episode): a tabletop interaction and an ASR episode (speech-only layout)."""
    return [(3, tabletop("ellsa")[0]), (7, speech_only_episode("asr"))]


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("cache")
    TokenCache.build(root, episodes(), system("ellsa"))
    return root


def test_cached_timelines_equal_the_uncached_ones(built: Path) -> None:
    sysm = system("ellsa")
    cache = TokenCache.open(built, sysm)
    assert cache.keys() == [3, 7] and 3 in cache and len(cache) == 2
    ep, plain = tabletop("ellsa")
    assert_same(episode_timeline(ep, sysm, cache=cache, key=3), plain)
    asr = speech_only_episode("asr")
    assert_same(episode_timeline(asr, sysm, cache=cache, key=7), episode_timeline(asr, sysm))
    # what is stored: VQ codes, FAST ids, text ids, fbank and the frozen encoder's frames
    parts = cache.episode(3, ep)
    assert set(parts) == {"speech_in", "image_front", "image_wrist", "text_out", "action_out"}
    assert set(parts["speech_in"][0]) == {"fbank", "encoder"}
    assert parts["speech_in"][0]["fbank"].shape == (100, 80)
    assert parts["image_front"][0]["codes"].shape == (64,)
    assert max(parts["image_front"][0]["codes"]) < 256  # the codebook's ids, not the expert's
    assert sorted(parts["action_out"]) == sorted(
        k for k, b in enumerate(plain.blocks) if "action_out" in b.content
    )
    assert sorted(parts["text_out"]) == [0, 1]  # per answer
    # memory-mapped numpy files beside an index
    files = sorted(p.name for p in (built / "episodes").iterdir())
    assert "00000003.json" in files and "00000003.float32.npy" in files
    assert isinstance(np.load(built / "episodes" / "00000003.int64.npy", mmap_mode="r"), np.memmap)


def test_training_example_from_the_cache(built: Path) -> None:
    sysm = system("ellsa")
    cache = TokenCache.open(built, sysm)
    ep = tabletop("ellsa")[0]
    cached = training_example(ep, sysm, cache=cache, key=3)
    assert cached.inputs["speech_in"].frozen
    plain = training_example(ep, sysm)
    a, b = cached.encode(sysm), plain.encode(sysm)
    for x, y in zip(a.blocks, b.blocks, strict=True):
        torch.testing.assert_close(
            x.content["speech_in"], y.content["speech_in"], atol=1e-6, rtol=0
        )
        assert x.content["image_wrist"] == y.content["image_wrist"]


def test_build_is_resumable_and_deterministic(built: Path, tmp_path: Path) -> None:
    sysm = system("ellsa")
    index = built / "episodes" / "00000003.json"
    stamp = index.stat().st_mtime_ns
    short = tabletop_episode(duration=3.0, seed=4)
    cache = TokenCache.build(built, [*episodes(), (9, short)], sysm)  # resumes: only 9 is new
    assert index.stat().st_mtime_ns == stamp and cache.keys() == [3, 7, 9]
    assert not list((built / "episodes").glob("*.tmp"))

    again = tmp_path / "again"
    TokenCache.build(again, [(3, tabletop("ellsa")[0]), (7, speech_only_episode("asr"))], sysm)

    def digest(root: Path, name: str) -> str:
        return hashlib.sha256((root / name).read_bytes()).hexdigest()

    for name in ["manifest.json", *(f"episodes/{p.name}" for p in (again / "episodes").iterdir())]:
        assert digest(again, name) == digest(built, name), name

    with pytest.raises(TokenCacheError, match="key 3 holds another episode"):
        TokenCache.build(again, [(3, short)], sysm)
    with pytest.raises(TokenCacheError, match="key 9 was built from another episode"):
        episode_timeline(tabletop("ellsa")[0], sysm, cache=cache, key=9)
    with pytest.raises(TokenCacheError, match=r"has no episode 12 \(3 episodes, keys 3\.\.9\)"):
        cache.episode(12)


def test_other_block_length_or_tokenizer_is_refused_by_name(built: Path) -> None:
    with pytest.raises(
        TokenCacheError, match=r"block length 1\.0 s \(cache\) vs 0\.48 s \(system\)"
    ):
        TokenCache.open(built, system("ellsa_block048"))
    sysm = system("ellsa")
    image = sysm.modalities["image"]
    real = image.tokenizer
    from sa_moe.plugins.vision.vqvae import VQImageTokenizer, VQVAEConfig

    torch.manual_seed(1)
    image.tokenizer = VQImageTokenizer.from_config(VQVAEConfig(codebook_size=256))
    try:
        with pytest.raises(TokenCacheError) as info:
            TokenCache.open(built, sysm)
        msg = str(info.value)
        assert "image_front.image_tokenizer" in msg and "image_wrist.image_tokenizer" in msg
        assert "speech_in" not in msg and "rebuild it" in msg
        with pytest.raises(TokenCacheError, match="image_tokenizer.*overwrite=True"):
            TokenCache.build(built, [], sysm)
    finally:
        image.tokenizer = real
    TokenCache.open(built, sysm)  # the real tokenizer again: accepted


def test_unfrozen_encoder_caches_fbank_only(tmp_path: Path) -> None:
    """A trainable encoder is not cached: fbank frames are, and the encoder runs on them."""
    sysm = system("ellsa")
    frontend = sysm.modality("speech_in").frontend
    assert set(cache_fingerprints(sysm)["segments"]["speech_in"]) == {"fbank", "encoder"}
    frozen_root = tmp_path / "frozen"
    TokenCache.build(frozen_root, [], sysm)
    frontend.freeze_encoder(False)
    try:
        with pytest.raises(TokenCacheError, match=r"speech_in\.encoder: \w+ \(cache\) vs absent"):
            TokenCache.open(frozen_root, sysm)
        asr = speech_only_episode("asr")
        cache = TokenCache.build(tmp_path / "fbank", [(0, asr)], sysm)
        assert set(cache.episode(0)["speech_in"][0]) == {"fbank"}
        with torch.no_grad():
            assert_same(
                episode_timeline(asr, sysm, cache=cache, key=0), episode_timeline(asr, sysm)
            )
    finally:
        frontend.freeze_encoder(True)
