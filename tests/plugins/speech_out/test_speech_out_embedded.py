"""The embedded default: streaming equals offline chunked synthesis; the session hook; the loop
writes the model's voice; weights and parameter kinds."""

import json

import numpy as np
import pytest
import torch

from sa_moe.plugins.speech_out import SpeechOutputError
from sa_moe.plugins.speech_out.embedded import Chunk
from tests.plugins.speech_out.conftest import tiny_synthesizer

#: streaming and offline waveforms agree to this (float32, the same ops; measured: 0)
WAVE_TOL = 1e-5


def _stream_chunks(seed=1, blocks=8):
    """Chunks of 3..8 text positions, with silent blocks (None) between some of them."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for k in range(blocks):
        if k in (2, 5):
            out.append(None)
            continue
        n = int(torch.randint(3, 9, (1,), generator=g))
        out.append(
            Chunk(
                torch.randn(n, 64, generator=g), torch.randint(0, 100, (n,), generator=g).tolist()
            )
        )
    return out


@pytest.mark.parametrize("block_seconds", [1.0, 0.48])
def test_streaming_equals_the_same_chunked_synthesis_offline(block_seconds):
    so = tiny_synthesizer(max_units_per_chunk=60, n_iter=8)
    with torch.no_grad():
        so.head.bias[so.eoc] = 1.0  # an untrained LM that ends its chunks at varied lengths
    chunks = _stream_chunks()
    so.start(1, block_seconds=block_seconds)
    units, mels, waves, backlog = [], [], [], []
    k = 0
    while k < len(chunks) or so.backlog():
        ch = chunks[k] if k < len(chunks) else None
        w = so.step(None if ch is None else ch.hidden, None if ch is None else ch.text_ids)
        st, r = so.stream_state(), so.reports[0]
        units.append(list(st.last_units) if r.spoken_units else [])
        mels.append(st.last_mel if r.spoken_units else torch.zeros(0, 80))
        waves.append(w)
        backlog.append(r.backlog)
        k += 1
    budget = so.units_per_block
    assert budget == (25 if block_seconds == 1.0 else 12)
    assert max(len(u) for u in units) == budget and max(backlog) > 0  # the budget binds
    off = so.synthesize_offline(chunks)
    assert so.stream_state().chunks == off.chunk_units  # units per chunk: exactly
    assert len({len(u) for u in off.chunk_units}) > 2  # varied chunk lengths
    assert units == off.block_units  # units per block: exactly
    for a, b in zip(mels, off.block_mel, strict=True):
        assert torch.equal(a, b)  # mel: exactly
    for a, b in zip(waves, off.block_wave, strict=True):
        assert a.shape == b.shape == (640 * (len(a) // 640),)
        assert (np.abs(a - b).max() if len(a) else 0.0) <= WAVE_TOL


def test_the_session_hook_speaks_hidden_states_within_the_budget():
    so = tiny_synthesizer(max_units_per_chunk=40)
    w = so("one two three", torch.randn(4, 64))
    assert w.dtype == np.float32 and len(w) == 25 * 640 and np.isfinite(w).all()
    assert so.backlog() == 15 and so.reports[0].new_units == 40
    with pytest.raises(SpeechOutputError, match=r"expected \[N, 64\]"):
        so("hi", torch.randn(2, 32))
    with pytest.raises(SpeechOutputError, match="no hidden states and no text ids"):
        so.step(None, None, words="hello")


def test_duplex_loop_writes_the_models_voice(fast_tok, tmp_path):
    from sa_moe.plugins.envs.tabletop import TabletopEnv
    from sa_moe.plugins.speech.tts import EspeakSynthesizer
    from sa_moe.plugins.speech_out.wav import read_wav
    from sa_moe.runtime import DuplexSession
    from sa_moe.runtime.loop import Utterance, run_episode, write_outputs
    from tests.conftest import make_system
    from tests.runtime.test_session import _always_cancel

    system = make_system(fast_tok)
    text = system.modalities["text"].tokenizer
    system.tokenizers["text"] = text
    _always_cancel(system)  # says "Action Cancelled" in every block
    vocab = system.experts["speech"].vocab_size
    so = tiny_synthesizer(max_units_per_chunk=40, text_vocab=vocab, tokenizer=text, n_iter=4)
    session = DuplexSession(system, max_action_tokens=8, speech_output=so)
    tts = EspeakSynthesizer(cache_dir=tmp_path / "tts")
    env = TabletopEnv("spatial", 0, image_size=32)
    try:
        rec, frames = run_episode(
            session,
            env,
            [Utterance(0.2, "stop", "interrupt")],
            synthesize=lambda t, s: tts.synthesize(t, seed=s),
            seconds=2,
            steps_per_action=2,
            progress=False,
        )
    finally:
        env.close()
    assert [b.said for b in rec.blocks] == ["Action Cancelled"] * 2
    assert [b.speech_backlog for b in rec.blocks] == [15, 30]  # 40 units a block, 25 spoken
    model = rec.audio["model"]
    assert rec.speech_sample_rate == 16000
    # block k's audio plays from the end of block k; the 30-unit backlog right after the last
    assert len(model) == 16000 * 3 + 30 * 640
    assert not model[:16000].any() and np.abs(model[16000:]).max() > 0
    paths = write_outputs(rec, frames, tmp_path / "run")
    mono, rate = read_wav(paths["speech"])
    assert rate == 16000 and mono.shape == (1, len(model))
    stereo, _ = read_wav(paths["dialogue"])
    assert stereo.shape[0] == 2 and np.abs(stereo[0]).max() > 0.05  # the user's "stop"
    data = json.loads(paths["record"].read_text())
    assert "audio" not in data and data["blocks"][1]["speech_backlog"] == 30


def test_weights_round_trip_and_parameter_kinds(fast_tok, tmp_path):
    from safetensors.torch import save_file

    from sa_moe.train.params import collect_parameters
    from tests.conftest import make_system

    a = tiny_synthesizer(seed=1)
    save_file(
        {f"speech_output.{k}": v for k, v in a.state_dict().items()},
        str(tmp_path / "m.safetensors"),
    )
    b = tiny_synthesizer(seed=2, weights=tmp_path / "m.safetensors")
    h = torch.randn(5, 64)
    a.start(1), b.start(1)
    assert np.array_equal(a.step(h, [1, 2]), b.step(h, [1, 2]))
    with pytest.raises(SpeechOutputError, match=r"decoder.embed.weight of shape \(513, 32\)"):
        tiny_synthesizer(decoder_hidden=16, weights=tmp_path / "m.safetensors")
    system = make_system(fast_tok)
    system.speech_output = a
    kinds = {}
    for tp in collect_parameters(system):
        if tp.owner == "speech_output":
            kinds.setdefault(tp.kind, []).append(tp.name)
    assert set(kinds) == {"synthesizer_connector", "synthesizer"}
    assert all(n.startswith("speech_output.connector.") for n in kinds["synthesizer_connector"])
    assert len(kinds["synthesizer_connector"]) == 6  # Linear, Linear, LayerNorm: weight + bias


def test_the_session_hook_speaks_per_item_in_a_batch(fast_tok):
    """A 2-stream session: each item's words go to its own synthesizer stream (its own units,
    backlog and context); item 0 of the batch speaks as the same item alone."""
    from sa_moe.runtime import BlockInput, DuplexSession, RuntimeSetupError
    from tests.conftest import make_system
    from tests.runtime.test_session import _always_cancel

    system = make_system(fast_tok)
    text = system.modalities["text"].tokenizer
    system.tokenizers["text"] = text
    _always_cancel(system)  # "Action Cancelled" in every block, every item
    vocab = system.experts["speech"].vocab_size
    so = tiny_synthesizer(max_units_per_chunk=40, text_vocab=vocab, tokenizer=text, n_iter=4)
    session = DuplexSession(system, max_action_tokens=8, speech_output=so)
    session.reset(2)
    assert so.batch == 2
    rng = np.random.default_rng(0)
    frames = {
        k: rng.integers(0, 255, (2, 64, 64, 3), dtype=np.uint8)
        for k in ("agentview_image", "robot0_eye_in_hand_image")
    }
    audio = np.zeros((2, 16000), np.float32)
    out = session.step(BlockInput(audio, frames))
    waves = [it.audio for it in out.items]
    assert all(w is not None and np.abs(w).max() > 0 for w in waves)
    assert so.backlog(0) == so.backlog(1) == 15  # 40 units each, 25 spoken, per item
    # alone, item 0 speaks the same
    alone = tiny_synthesizer(max_units_per_chunk=40, text_vocab=vocab, tokenizer=text, n_iter=4)
    single = DuplexSession(system, max_action_tokens=8, speech_output=alone)
    one = single.step(BlockInput(audio[0], {k: v[0] for k, v in frames.items()})).items[0]
    np.testing.assert_allclose(one.audio, waves[0], atol=1e-5)
    # a plain (words, hidden) callable speaks for one stream only: refused for a batch
    plain = DuplexSession(system, max_action_tokens=8, speech_output=lambda w, h: np.zeros(10))
    with pytest.raises(RuntimeSetupError, match="batch_size=2.*item"):
        plain.reset(2)
