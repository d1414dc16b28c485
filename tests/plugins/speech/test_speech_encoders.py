import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sa_moe.plugins.speech.encoder import CausalConvSubsampling
from sa_moe.plugins.speech.features import LogMelFbank
from sa_moe.plugins.speech.mamba import (
    MambaEncoderConfig,
    MambaStreamingEncoder,
    build_mamba_encoder,
)
from sa_moe.plugins.speech.transformer import (
    CausalTransformerEncoder,
    build_causal_transformer_encoder,
    chunk_mask,
)

ATOL = 1e-5


def _encoders():
    return {
        "mamba": build_mamba_encoder("tiny").eval(),
        "transformer": build_causal_transformer_encoder("tiny", chunk_size=5).eval(),
        "transformer_window": build_causal_transformer_encoder(
            "tiny", chunk_size=5, left_chunks=2
        ).eval(),
    }


@pytest.fixture(scope="module")
def encoders():
    torch.manual_seed(0)
    return _encoders()


@pytest.fixture(scope="module")
def speech_feats(utterance):
    """Log-mel of real synthesized speech, two streams (the second reversed in time)."""
    f = LogMelFbank()(torch.from_numpy(np.tile(utterance, 2)[: 280 * 160]))
    return torch.cat([f, f.flip(1)])  # [2, 280, 80]


@pytest.mark.parametrize("name", ["mamba", "transformer", "transformer_window"])
@pytest.mark.parametrize("cuts", [[100, 100, 80], [48] * 5 + [40], [20, 3, 57, 1, 99, 100]])
def test_streaming_equals_whole_utterance(encoders, speech_feats, name, cuts):
    enc = encoders[name]
    with torch.no_grad():
        whole = enc(speech_feats)
        state = enc.init_state(2)
        parts, i = [], 0
        for n in cuts:
            out, state = enc.step(speech_feats[:, i : i + n], state)
            parts.append(out)
            i += n
    streamed = torch.cat(parts, dim=1)
    assert whole.shape == (2, 70, enc.output_dim)
    assert streamed.shape == whole.shape
    torch.testing.assert_close(streamed, whole, atol=ATOL, rtol=0)
    assert whole.abs().mean() > 0.1  # not a degenerate all-zero output


@pytest.mark.parametrize("name", ["mamba", "transformer"])
def test_causal_future_never_changes_the_past(encoders, speech_feats, name):
    enc = encoders[name]
    changed = speech_feats.clone()
    changed[:, 200:] = torch.randn_like(changed[:, 200:]) * 4 + 10
    with torch.no_grad():
        a, b = enc(speech_feats), enc(changed)
    # encoder frame t sees fbank frames < 4 (t + 1); the transformer's chunk of 5 frames looks
    # ahead within its chunk, so compare up to the last chunk boundary before frame 50
    assert torch.equal(a[:, :50], b[:, :50])
    assert not torch.allclose(a[:, 50:], b[:, 50:])


def test_subsampling_rate_and_causal_conv_state():
    sub = CausalConvSubsampling(80, 4, 16)
    x = torch.randn(1, 103, 80)
    y, _ = sub(x)
    assert y.shape == (1, 103 // 4, 16)
    out, state, parts = None, None, []
    for i in range(0, 103, 7):
        out, state = sub(x[:, i : i + 7], state)
        parts.append(out)
    torch.testing.assert_close(torch.cat(parts, 1), y, atol=1e-6, rtol=0)


def test_mamba_backbone_is_transformers_mamba_and_paper_preset():
    enc = build_mamba_encoder("tiny", num_layers=3)
    from transformers import MambaModel

    assert isinstance(enc.backbone, MambaModel) and len(enc.backbone.layers) == 3
    paper = MambaEncoderConfig.preset("paper")
    assert (paper.hidden_size, paper.num_layers) == (2048, 32)
    with pytest.raises(
        ValueError,
        match=r"unknown Mamba encoder preset 'huge'; available: \['paper', 'small', 'tiny'\]",
    ):
        MambaEncoderConfig.preset("huge")


def test_mamba_state_is_carried_not_restarted(encoders, speech_feats):
    """Block 2 encoded from a fresh state differs from block 2 of the stream: state matters."""
    enc = encoders["mamba"]
    with torch.no_grad():
        state = enc.init_state(2)
        _, state = enc.step(speech_feats[:, :100], state)
        carried, _ = enc.step(speech_feats[:, 100:200], state)
        fresh, _ = enc.step(speech_feats[:, 100:200], enc.init_state(2))
    assert (carried - fresh).abs().max() > 1e-2
    assert (
        state.frames == 25
        and state.ssm[0].shape == (2, 64, 8)
        and state.conv[0].shape == (2, 64, 3)
    )


def test_transformer_kv_cache_is_windowed(encoders, speech_feats):
    enc = encoders["transformer_window"]
    with torch.no_grad():
        state = enc.init_state(2)
        for i in range(0, 280, 40):
            _, state = enc.step(speech_feats[:, i : i + 40], state)
    k, v, pos = state.cache[0]
    # 70 frames seen; the next chunk (index 14) attends chunks 12 and 13 only
    assert state.frames == 70 and pos.tolist() == list(range(60, 70)) and k.shape[2] == 10
    unbounded = encoders["transformer"]
    with torch.no_grad():
        _, st = unbounded.step(speech_feats, unbounded.init_state(2))
    assert st.cache[0][0].shape[2] == 70


def test_chunk_mask_pattern():
    m = chunk_mask(torch.arange(6), torch.arange(6), chunk=2, left_chunks=1)
    expected = torch.tensor(
        [
            [1, 1, 0, 0, 0, 0],
            [1, 1, 0, 0, 0, 0],
            [1, 1, 1, 1, 0, 0],
            [1, 1, 1, 1, 0, 0],
            [0, 0, 1, 1, 1, 1],
            [0, 0, 1, 1, 1, 1],
        ],
        dtype=torch.bool,
    )
    assert torch.equal(m, expected)


@pytest.mark.parametrize("build", [build_mamba_encoder, build_causal_transformer_encoder])
def test_batch_mismatch_is_an_error(build):
    enc = build("tiny")
    assert isinstance(enc, MambaStreamingEncoder | CausalTransformerEncoder)
    with pytest.raises(ValueError, match="state is for batch size 1, features have 2"):
        enc.step(torch.zeros(2, 8, 80), enc.init_state(1))


_MAMBA = None


@settings(max_examples=10, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=60), min_size=1, max_size=8))
def test_mamba_streaming_equals_whole_for_any_cuts(cuts):
    global _MAMBA
    if _MAMBA is None:
        torch.manual_seed(1)
        _MAMBA = build_mamba_encoder("tiny").eval()
    enc = _MAMBA
    feats = torch.randn(1, sum(cuts), 80) * 4 + 10
    with torch.no_grad():
        whole = enc(feats)
        state, parts, i = enc.init_state(1), [], 0
        for n in cuts:
            out, state = enc.step(feats[:, i : i + n], state)
            parts.append(out)
            i += n
    torch.testing.assert_close(torch.cat(parts, dim=1), whole, atol=ATOL, rtol=0)
