import numpy as np
import pytest
import torch
from transformers import LlamaConfig

from sa_moe.plugins.speech.audio import AudioError, chunk_blocks
from sa_moe.plugins.speech.frontend import (
    HALF_SECOND,
    ONE_SECOND,
    SPEECH_BOUNDARY_TOKENS,
    SpeechBlockSpec,
    SpeechFrontEnd,
    SpeechLayoutError,
    build_speech_frontend,
)
from sa_moe.plugins.speech.mamba import build_mamba_encoder
from sa_moe.plugins.speech.transformer import build_causal_transformer_encoder


def make(encoder: str, block: SpeechBlockSpec, hidden: int = 24) -> SpeechFrontEnd:
    torch.manual_seed(0)
    if encoder == "mamba":
        enc = build_mamba_encoder("tiny")
    else:
        enc = build_causal_transformer_encoder("tiny", chunk_size=block.encoder_frames)
    return SpeechFrontEnd(enc, block=block, hidden_size=hidden).eval()


def test_block_arithmetic():
    assert (ONE_SECOND.block_samples, ONE_SECOND.feature_frames, ONE_SECOND.encoder_frames) == (
        16000,
        100,
        25,
    )
    assert (ONE_SECOND.embeddings_per_block, ONE_SECOND.segment) == (5, 5)
    assert (HALF_SECOND.block_samples, HALF_SECOND.feature_frames, HALF_SECOND.encoder_frames) == (
        7680,
        48,
        12,
    )
    assert (HALF_SECOND.embeddings_per_block, HALF_SECOND.segment) == (2, 6)
    with pytest.raises(
        SpeechLayoutError,
        match=r"0\.5 s block is 12\.5 encoder frames at 25 Hz.*multiple of 0\.04 s",
    ):
        SpeechBlockSpec(0.5, 2)
    with pytest.raises(
        SpeechLayoutError, match=r"25 encoder frames .* cannot be split into 4 embeddings"
    ):
        SpeechBlockSpec(1.0, 4)


@pytest.mark.parametrize("encoder", ["mamba", "transformer"])
@pytest.mark.parametrize("block", [ONE_SECOND, HALF_SECOND], ids=["1s", "0.48s"])
def test_streaming_blocks_equal_whole_utterance(encoder, block, utterance):
    se = make(encoder, block)
    with torch.no_grad():
        whole = se.utterance_embeddings(utterance)
        se.reset()
        streamed = [se.block_embeddings(b) for b in chunk_blocks(utterance, block.block_seconds)]
    n_blocks = -(-utterance.size // block.block_samples)
    assert len(streamed) == n_blocks == se.blocks_seen
    assert all(e.shape == (block.embeddings_per_block, 24) for e in streamed)
    assert whole.shape == (n_blocks * block.embeddings_per_block, 24)
    torch.testing.assert_close(torch.cat(streamed), whole, atol=1e-5, rtol=0)


@pytest.mark.parametrize("block", [ONE_SECOND, HALF_SECOND], ids=["1s", "0.48s"])
def test_embeddings_per_block_for_any_length(block, utterance):
    se = make("mamba", block)
    n = block.block_samples
    with torch.no_grad():
        for length in (1, 100, n - 1, n, n + 1, 2 * n + 17, 3 * n):
            audio = utterance[:length] if length <= utterance.size else np.resize(utterance, length)
            emb = se.utterance_embeddings(audio, check=False)
            blocks = -(-length // n)
            assert (
                emb.shape
                == (blocks * block.embeddings_per_block, 24)
                == (se.num_embeddings(length), 24)
            )
        # the last partial block is the zero-padded block: same embeddings as explicit padding
        partial = utterance[: 2 * n + 17]
        padded = np.concatenate([partial, np.zeros(n - 17, np.float32)])
        torch.testing.assert_close(
            se.utterance_embeddings(partial), se.utterance_embeddings(padded), atol=0, rtol=0
        )


def test_batched_streams_match_single_streams(utterance):
    se = make("mamba", ONE_SECOND)
    a = utterance[:32000]
    b = np.ascontiguousarray(utterance[:32000][::-1])
    with torch.no_grad():
        se.reset(2)
        batched = torch.cat(
            [
                se.block_embeddings(blk)
                for blk in torch.stack([chunk_blocks(a, 1.0), chunk_blocks(b, 1.0)], 1)
            ],
            dim=1,
        )
        singles = []
        for x in (a, b):
            se.reset()
            singles.append(torch.cat([se.block_embeddings(blk) for blk in chunk_blocks(x, 1.0)]))
    assert batched.shape == (2, 10, 24)
    torch.testing.assert_close(batched, torch.stack(singles), atol=1e-5, rtol=0)


def test_reset_starts_a_new_stream(utterance):
    se = make("mamba", ONE_SECOND)
    blocks = chunk_blocks(utterance, 1.0)
    with torch.no_grad():
        se.reset()
        first = se.block_embeddings(blocks[0])
        second = se.block_embeddings(blocks[1])
        se.reset()
        again = se.block_embeddings(blocks[1])  # block 1 heard from a fresh state
    assert not torch.allclose(second, again, atol=1e-3)
    se.reset()
    with torch.no_grad():
        torch.testing.assert_close(se.block_embeddings(blocks[0]), first, atol=0, rtol=0)


def test_bad_blocks_raise_clear_errors():
    se = make("mamba", ONE_SECOND)
    with pytest.raises(
        AudioError,
        match=r"\[16000\] or \[batch, 16000\] samples .*got shape \(15999,\).*chunk_blocks",
    ):
        se.block_embeddings(torch.zeros(15999))
    with pytest.raises(AudioError, match="non-finite"):
        se.block_embeddings(torch.full((16000,), float("nan")))
    se.reset()
    assert se.block_embeddings(torch.zeros(16000)).shape == (5, 24)  # a silent block is normal
    with pytest.raises(ValueError, match="started with batch size 1, this block has 2"):
        se.block_embeddings(torch.zeros(2, 16000))
    with pytest.raises(AudioError, match="utterance 0 is silent"):
        se.utterance_embeddings(np.zeros(16000, np.float32))
    with pytest.raises(
        SpeechLayoutError, match="chunk_size 5 does not divide the 12 encoder frames"
    ):
        SpeechFrontEnd(
            build_causal_transformer_encoder("tiny", chunk_size=5), block=HALF_SECOND, hidden_size=8
        )
    with pytest.raises(ValueError, match="needs an expert or a hidden_size"):
        SpeechFrontEnd(build_mamba_encoder("tiny"))


def test_frozen_encoder_trains_only_the_adapter(utterance):
    se = make("mamba", ONE_SECOND).train()
    assert se.encoder_frozen and not se.encoder.training and se.adapter.training
    se.utterance_embeddings(utterance).pow(2).mean().backward()
    assert all(p.grad is None for p in se.encoder.parameters())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in se.adapter.parameters())
    se.freeze_encoder(False)
    se.train()
    se.zero_grad()
    se.utterance_embeddings(utterance).pow(2).mean().backward()
    trained = [p for p in se.encoder.backbone.layers.parameters() if p.grad is not None]
    assert trained and any(p.grad.abs().sum() > 0 for p in trained)


def test_with_a_core_expert_in_samoe(utterance):
    """The embeddings land in the LLM expert's space and drive SA-MoE through `embeds`."""
    from sa_moe.model import SAMoE
    from sa_moe.model.expert import Expert

    cfg = LlamaConfig(
        vocab_size=64, hidden_size=32, intermediate_size=64, num_hidden_layers=2,
        num_attention_heads=4, num_key_value_heads=2,
    )  # fmt: skip
    expert = Expert.from_config("speech", cfg, seed=0)
    se = build_speech_frontend(build_mamba_encoder("tiny"), expert=expert).eval()
    ids = se.boundary_ids
    assert list(ids) == list(SPEECH_BOUNDARY_TOKENS) and min(ids.values()) >= 64
    assert expert.vocab_size == 66 and se.hidden_size == 32 and se.expert is expert
    llm = {id(p) for p in expert.parameters()}
    assert not llm & {id(p) for p in se.parameters()}  # the LLM belongs to SAMoE, not to se
    model = SAMoE([expert]).eval()

    def run(audio_block: torch.Tensor) -> torch.Tensor:
        se.reset()
        emb = se.block_embeddings(audio_block)  # [5, 32]
        start, end = ids[SPEECH_BOUNDARY_TOKENS[0]], ids[SPEECH_BOUNDARY_TOKENS[1]]
        input_ids = torch.tensor([[start] + [0] * 5 + [end]])
        embed_mask = torch.tensor([[False] + [True] * 5 + [False]])
        out = model(input_ids, torch.zeros_like(input_ids), embed_mask=embed_mask, embeds={0: emb})
        return out.logits[0]

    blocks = chunk_blocks(utterance, 1.0)
    with torch.no_grad():
        a, b = run(blocks[0]), run(blocks[1])
    assert a.shape == (7, 66)
    assert torch.equal(a[0], b[0])  # <speech_start> precedes the audio: same logits
    assert (a[1:] - b[1:]).abs().max() > 1e-4  # different speech, different outputs
