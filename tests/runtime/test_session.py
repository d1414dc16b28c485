import numpy as np
import pytest
import torch

from sa_moe.runtime import BlockInput, DuplexSession, LatencyReport, RuntimeSetupError

from .conftest import make_parts


def blocks(n, seed=0, speech_blocks=(0, 1)):
    """Scripted input: noise-like 'speech' in some blocks, silence elsewhere, random frames."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        amp = 0.1 if k in speech_blocks else 0.0
        audio = (rng.standard_normal(16000) * amp).astype(np.float32)
        frames = {
            "image_front": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
            "image_wrist": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
        }
        yield BlockInput(audio, frames)


def test_incremental_and_reprefill_give_identical_greedy_outputs(fast_tok):
    """Same context in both backends (no windows): same greedy ids and hidden states, although
    one appends block by block with a streaming encoder and the other rebuilds everything and
    re-encodes the whole utterance every block."""
    parts = make_parts(fast_tok, history=False)
    inc = DuplexSession(parts, backend="incremental", max_action_tokens=8)
    ref = DuplexSession(parts, backend="reprefill", max_action_tokens=8)
    for k, inp in enumerate(blocks(20)):
        a, b = inc.step(inp), ref.step(inp)
        assert a.items[0].text_ids == b.items[0].text_ids, k
        assert a.items[0].action_ids == b.items[0].action_ids, k
        torch.testing.assert_close(a.items[0].hidden, b.items[0].hidden, atol=1e-4, rtol=0)
    assert len(inc.cache) == len(ref.cache)  # same rows; the last <eoa> is still to be fed in both


def test_history_windows_bound_the_cache(fast_tok):
    parts = make_parts(fast_tok, history=True)
    s = DuplexSession(parts, max_action_tokens=8)
    sizes = []
    for inp in blocks(8):
        s.step(inp)
        sizes.append(len(s.cache))
    growth = {b - a for a, b in zip(sizes[2:], sizes[3:])}
    assert growth == {7 + 10}  # only speech (7) and text (<= 10) rows of each block stay
    assert set(
        s.cache.meta.block[0][s.cache.meta.segment[0] == parts.layout.tag("image_front")].tolist()
    ) == {7}


def test_block_outputs_and_latency(parts):
    s = DuplexSession(parts, max_action_tokens=16)
    outs = [s.step(inp) for inp in blocks(4)]
    for o in outs:
        it = o.items[0]
        assert it.text_ids[-1] == s.eot
        assert len(it.text_ids) <= 9 and it.action_ids[-1] == s.eoa
        assert set(it.action_ids[:-1]) <= set(parts.action_allowed_ids().tolist())
        if it.actions is not None:
            assert it.actions.shape == (10, 7) and np.isfinite(it.actions).all()
            assert set(np.unique(it.actions[:, -1])) <= {-1.0, 1.0}
        assert it.hidden.shape == (len([t for t in it.text_ids if t not in (s.eot, s.silence)]), 64)
        assert set(o.timings) == {"encode", "prefill", "text_decode", "action_decode", "evict"}
    rep = LatencyReport.from_outputs(outs)
    assert 0 < rep.p50 <= rep.p90
    assert rep.summary()["realtime_factor_p90"] == rep.p90


def test_batched_session_matches_single_streams(fast_tok):
    parts = make_parts(fast_tok)
    single = []
    for seed in (1, 2):
        s = DuplexSession(parts, max_action_tokens=6)
        single.append([s.step(inp).items[0] for inp in blocks(3, seed=seed)])
    s = DuplexSession(parts, max_action_tokens=6)
    with s.streaming(2):
        for k, (a, b) in enumerate(zip(blocks(3, seed=1), blocks(3, seed=2), strict=True)):
            inp = BlockInput(
                np.stack([a.audio, b.audio]),
                {n: np.stack([a.frames[n], b.frames[n]]) for n in a.frames},
            )
            out = s.step(inp)
            for i in range(2):
                assert out.items[i].text_ids == single[i][k].text_ids
                assert out.items[i].action_ids == single[i][k].action_ids


def test_speech_only_mode_emits_dummy_actions(fast_tok):
    parts = make_parts(fast_tok, mode="speech_only")
    s = DuplexSession(parts, task="qa")
    for inp in blocks(3):
        it = s.step(BlockInput(inp.audio)).items[0]
        assert it.action_ids == [*s.dummy_ids, s.eoa]
        assert it.actions is None and not it.acting


def test_malformed_outputs_never_crash_and_are_reported(fast_tok):
    parts = make_parts(fast_tok)
    s = DuplexSession(parts, constrain_actions=False, max_action_tokens=12)
    problems = []
    for inp in blocks(5):
        it = s.step(inp).items[0]
        problems += it.problems
    assert any("missing <eot>" in p for p in problems)  # random weights never close the text
    assert any("FAST" in p or "outside" in p for p in problems)  # unconstrained action ids


def test_reprefill_is_batch_one_and_bad_audio_is_clear(parts):
    with pytest.raises(RuntimeSetupError, match="batch size 1"):
        DuplexSession(parts, backend="reprefill").reset(2)
    s = DuplexSession(parts)
    with pytest.raises(ValueError, match="16000"):
        s.step(BlockInput(np.zeros(8000, dtype=np.float32)))
    with pytest.raises(ValueError, match="non-finite samples"):
        s.step(BlockInput(np.full(16000, np.nan, dtype=np.float32)))


def _always_cancel(parts):
    """Turn the speech expert into a bigram model that answers every <bot> with
    'Action Cancelled' <eot>: attention/MLP outputs zeroed, so a position's hidden state is its
    own token's embedding; embeddings of the chain tokens are basis vectors and the LM head maps
    each to the next token of the chain."""
    ex = parts.model.experts[0]
    bot = parts.special("text_out", "<|text_start|>")
    eot = parts.special("text_out", "<|text_end|>")
    chain = [bot, *parts.text_tokenizer.encode("Action Cancelled"), eot]
    assert len(set(chain)) == len(chain)
    with torch.no_grad():
        for layer in ex.layers:
            layer.self_attn.o_proj.weight.zero_()
            layer.mlp.down_proj.weight.zero_()
        ex.norm.weight.fill_(1.0)
        ex.lm_head.weight.zero_()
        for j, (tok, nxt) in enumerate(zip(chain[:-1], chain[1:], strict=True)):
            ex.embed_tokens.weight[tok] = 0
            ex.embed_tokens.weight[tok, j] = 1.0
            ex.lm_head.weight[nxt, j] = 10.0
    return chain


def test_barge_in_action_cancelled_stops_the_arm_until_the_user_speaks_again(fast_tok):
    parts = make_parts(fast_tok)
    _always_cancel(parts)
    s = DuplexSession(parts, max_action_tokens=12)
    outs = [s.step(inp).items[0] for inp in blocks(4, speech_blocks=(0, 1))]
    assert all(o.text == "Action Cancelled" for o in outs)
    assert all(o.cancelled and o.actions is None and not o.acting for o in outs)
    # the model's action expert still produced real chunks: the runtime held the arm
    assert all(len(o.action_ids) > 1 for o in outs)
    # the user falls silent, gives a new instruction, stops: the arm is released
    s.cancel_phrase = "never said"
    rel = [s.step(inp).items[0] for inp in blocks(3, seed=5, speech_blocks=(1,))]
    assert [o.cancelled for o in rel] == [True, True, False]
    assert rel[-1].acting and rel[-1].actions.shape == (10, 7)
    # without the cancel phrase the same model acts
    s2 = DuplexSession(parts, max_action_tokens=12, cancel_phrase="something else")
    assert any(s2.step(inp).items[0].acting for inp in blocks(3))


def test_synthesizer_hook_gets_the_words_and_their_hidden_states(fast_tok):
    from sa_moe.plugins.speech.tts import EspeakSynthesizer

    parts = make_parts(fast_tok)
    _always_cancel(parts)
    tts = EspeakSynthesizer(cache=False)
    calls = []

    def speak(words, hidden):
        calls.append((words, tuple(hidden.shape)))
        return tts.synthesize(words, seed=0)

    s = DuplexSession(parts, max_action_tokens=4, synthesizer=speak)
    it = s.step(next(blocks(1))).items[0]
    n_words = len(parts.text_tokenizer.encode("Action Cancelled"))
    assert calls == [("Action Cancelled", (n_words, 64))]
    assert it.audio is not None and it.audio.ndim == 1 and len(it.audio) > 8000  # > 0.5 s at 16 kHz
    assert torch.count_nonzero(it.hidden.abs().sum(1)) == n_words  # every word has its state
