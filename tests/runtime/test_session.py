import numpy as np
import pytest
import torch

from sa_moe.errors import StreamError
from sa_moe.runtime import Arm, BargeIn, BlockInput, DuplexSession, LatencyReport, RuntimeSetupError

from .conftest import make_system

FRONT, WRIST = "agentview_image", "robot0_eye_in_hand_image"


def blocks(n, seed=0, speech_blocks=(0, 1)):
    """Scripted input: noise-like 'speech' in some blocks, silence elsewhere, random frames."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        amp = 0.1 if k in speech_blocks else 0.0
        audio = (rng.standard_normal(16000) * amp).astype(np.float32)
        obs = {
            FRONT: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
            WRIST: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
        }
        yield BlockInput(audio, obs)


def ids(item, segment):
    return item.outputs[segment].ids


def special(system, segment, token):
    return system.token_ids.id(system.layout.segment(segment).expert, token)


def test_incremental_and_reprefill_give_identical_greedy_outputs(fast_tok):
    """Same context in both backends (no windows): same greedy ids and hidden states, although
    one appends block by block with a streaming encoder and the other rebuilds everything and
    re-encodes the whole utterance every block."""
    system = make_system(fast_tok, history=False)
    inc = DuplexSession(system, backend="incremental", max_action_tokens=8)
    ref = DuplexSession(system, backend="reprefill", max_action_tokens=8)
    for k, inp in enumerate(blocks(20)):
        a, b = inc.step(inp).items[0], ref.step(inp).items[0]
        assert ids(a, "text_out") == ids(b, "text_out"), k
        assert ids(a, "action_out") == ids(b, "action_out"), k
        torch.testing.assert_close(a.hidden, b.hidden, atol=1e-4, rtol=0)
    assert len(inc.cache) == len(ref.cache)  # same rows; the last <eoa> is still to be fed in both


def test_history_windows_bound_the_cache(fast_tok):
    system = make_system(fast_tok, history=True)
    s = DuplexSession(system, max_action_tokens=8)
    sizes = []
    for inp in blocks(8):
        s.step(inp)
        sizes.append(len(s.cache))
    growth = {b - a for a, b in zip(sizes[2:], sizes[3:])}
    assert growth == {7 + 10}  # only speech (7) and text (<= 10) rows of each block stay
    tag = system.layout.tag("image_front")
    assert set(s.cache.meta.block[0][s.cache.meta.segment[0] == tag].tolist()) == {7}


def test_a_context_cap_bounds_every_segment_and_changes_nothing_before_it(fast_tok):
    """``context_blocks``: rows older than the cap leave (speech and text too), the prompt stays;
    before the cap binds the outputs equal the uncapped session's; the re-prefill backend's
    rebuilt context is bounded by the same rule."""
    from sa_moe.sequence.history import HistoryPolicy

    system = make_system(fast_tok, history=True)
    pol = HistoryPolicy.from_layout(system.layout).capped(3)
    assert pol.windows[0] is None and all(w is not None and w <= 3 for w in pol.windows[1:])
    free = DuplexSession(system, max_action_tokens=8)
    capped = DuplexSession(system, max_action_tokens=8, context_blocks=3)
    ref = DuplexSession(system, backend="reprefill", max_action_tokens=8, context_blocks=3)
    sizes, ref_sizes = [], []
    for k, inp in enumerate(blocks(9, speech_blocks=range(9))):
        a, b = free.step(inp).items[0], capped.step(inp).items[0]
        ref.step(inp)
        if k < 3:  # nothing has left yet
            assert ids(a, "text_out") == ids(b, "text_out"), k
        sizes.append(len(capped.cache))
        ref_sizes.append(len(ref.cache))
    meta = capped.cache.meta
    blocks_left = set(meta.block[0][meta.segment[0] > 0].tolist())
    assert blocks_left == {7, 8}  # with block 9 next: the last 3 blocks of every segment
    assert (meta.block[0] == -1).any()  # the prompt stays
    assert len(capped.cache) < len(free.cache)
    assert max(sizes[4:]) - min(sizes[4:]) <= 12  # flat once the cap binds
    assert max(ref_sizes[4:]) - min(ref_sizes[4:]) <= 12 < ref_sizes[3] - ref_sizes[0]
    with pytest.raises(RuntimeSetupError, match="context_blocks=0"):
        DuplexSession(system, context_blocks=0)


def test_block_outputs_and_latency(system):
    s = DuplexSession(system, max_action_tokens=16)
    allowed = set(
        system.modality("action_out").allowed_ids(system.layout.segment("action_out")).tolist()
    )
    outs = [s.step(inp) for inp in blocks(4)]
    for o in outs:
        it = o.items[0]
        text, act = it.outputs["text_out"], it.outputs["action_out"]
        assert 1 <= len(text.ids) <= 8
        assert 1 <= len(act.ids) <= 16 and set(act.ids) <= allowed
        # random weights: the constrained FAST ids decode (leniently) to a chunk that is executed
        assert it.acting and it.actions.shape == (10, 7) and np.isfinite(it.actions).all()
        assert set(np.unique(it.actions[:, -1])) <= {-1.0, 1.0}
        silence = special(system, "text_out", "<|silence|>")
        n_words = next((n for n, x in enumerate(text.ids) if x == silence), len(text.ids))
        if n_words:
            assert it.hidden.shape == (n_words, 64)
        else:  # a silent block has no word positions, so no states
            assert it.silence and it.hidden is None
        assert set(o.timings) == {"encode", "prefill", "decode", "evict"}
    rep = LatencyReport.from_outputs(outs)
    assert 0 < rep.p50 <= rep.p90
    assert rep.summary()["realtime_factor_p90"] == rep.p90


def test_batched_session_matches_single_streams(fast_tok):
    system = make_system(fast_tok)
    single = []
    for seed in (1, 2):
        s = DuplexSession(system, max_action_tokens=6)
        single.append([s.step(inp).items[0] for inp in blocks(3, seed=seed)])
    s = DuplexSession(system, max_action_tokens=6)
    with s.streaming(2):
        for k, (a, b) in enumerate(zip(blocks(3, seed=1), blocks(3, seed=2), strict=True)):
            inp = BlockInput(
                np.stack([a.audio, b.audio]), {n: np.stack([a.obs[n], b.obs[n]]) for n in a.obs}
            )
            out = s.step(inp)
            for i in range(2):
                for seg in ("text_out", "action_out"):
                    assert ids(out.items[i], seg) == ids(single[i][k], seg)


def test_speech_only_mode_emits_dummy_actions(fast_tok):
    system = make_system(fast_tok, mode="speech_only")
    s = DuplexSession(system, task="qa")
    dummy = system.fill_ids["action_out"]
    assert len(dummy) >= 2
    for inp in blocks(3):
        it = s.step(BlockInput(inp.audio)).items[0]  # no camera: speech-only needs none
        assert ids(it, "action_out") == dummy and it.outputs["action_out"].is_fill
        assert it.actions is None and not it.acting


def test_malformed_outputs_never_crash_and_are_reported(fast_tok):
    system = make_system(fast_tok, constrain=False)
    s = DuplexSession(system, max_action_tokens=12)
    problems = []
    for inp in blocks(5):
        problems += s.step(inp).items[0].problems
    assert any("missing <|text_end|>" in p for p in problems)  # random weights never close it
    assert any("outside FAST range" in p for p in problems)  # unconstrained action ids


def test_bad_inputs_are_clear(system):
    with pytest.raises(RuntimeSetupError, match="batch size 1"):
        DuplexSession(system, backend="reprefill").reset(2)
    with pytest.raises(RuntimeSetupError, match="backend must be"):
        DuplexSession(system, backend="fast")
    s = DuplexSession(system)
    inp = next(blocks(1))
    with pytest.raises(ValueError, match="16000"):
        s.step(BlockInput(np.zeros(8000, dtype=np.float32), inp.obs))
    with pytest.raises(ValueError, match="non-finite samples"):
        s.step(BlockInput(np.full(16000, np.nan, dtype=np.float32), inp.obs))
    with pytest.raises(
        StreamError, match=r"'robot0_eye_in_hand_image'.*it has \['agentview_image'\]"
    ):
        s.step(BlockInput(inp.audio, {FRONT: inp.obs[FRONT]}))  # a camera missing: named
    with pytest.raises(StreamError, match=r"audio has shape \(2, 16000\)"):
        s.step(BlockInput(np.zeros((2, 16000), np.float32), inp.obs))  # [2, S] on a B=1 stream


def _always_cancel(system):
    """Turn the speech expert into a bigram model that answers every <bot> with
    'Action Cancelled' <eot>: attention/MLP outputs zeroed, so a position's hidden state is its
    own token's embedding; embeddings of the chain tokens are basis vectors and the LM head maps
    each to the next token of the chain."""
    ex = system.model.experts[0]
    bot = special(system, "text_out", "<|text_start|>")
    eot = special(system, "text_out", "<|text_end|>")
    chain = [bot, *system.tokenizers["text"].encode("Action Cancelled"), eot]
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
    system = make_system(fast_tok)
    system.tokenizers["text"] = system.modalities["text"].tokenizer
    _always_cancel(system)
    s = DuplexSession(system, max_action_tokens=12)
    outs = [s.step(inp).items[0] for inp in blocks(4, speech_blocks=(0, 1))]
    assert all(o.text == "Action Cancelled" for o in outs)
    assert all(o.cancelled and o.actions is None and not o.acting for o in outs)
    # the model's action expert still produced real chunks: the runtime held the arm
    assert all(len(ids(o, "action_out")) > 1 for o in outs)
    assert s.state.behaviour[0].arm is Arm.HELD_WAIT_SILENCE  # the user is still speaking
    # the user falls silent, gives a new instruction, stops: the arm is released
    s.cancel_phrase = "never said"
    rel = [s.step(inp).items[0] for inp in blocks(3, seed=5, speech_blocks=(1,))]
    assert [o.cancelled for o in rel] == [True, True, False]
    assert rel[-1].acting and rel[-1].actions.shape == (10, 7)
    # without the cancel phrase the same model acts
    s2 = DuplexSession(system, max_action_tokens=12, cancel_phrase="something else")
    assert all(s2.step(inp).items[0].acting for inp in blocks(3))


def test_barge_in_state_machine_steps_through_its_named_states():
    b = BargeIn()
    assert b.step("fine", False, True, "action cancelled") is Arm.FREE
    assert b.step("Action cancelled", True, True, "action cancelled") is Arm.HELD_WAIT_SILENCE
    assert b.step("", True, True, "action cancelled") is Arm.HELD_WAIT_SILENCE
    assert b.step("", True, False, "action cancelled") is Arm.HELD_WAIT_SPEECH
    assert b.step("", True, True, "action cancelled") is Arm.HELD_SPEECH
    assert b.step("", True, False, "action cancelled") is Arm.FREE and not b.held


def test_snapshot_restore_continues_identically(system):
    s = DuplexSession(system, max_action_tokens=6)
    inputs = list(blocks(4))
    for inp in inputs[:2]:
        s.step(inp)
    snap = s.snapshot()
    a = [ids(s.step(inp).items[0], "action_out") for inp in inputs[2:]]
    n = len(s.cache)
    s.restore(snap)
    assert s.block == 2 and len(s.cache) < n
    b = [ids(s.step(inp).items[0], "action_out") for inp in inputs[2:]]
    assert a == b and len(s.cache) == n


def test_speech_output_gets_the_words_and_their_hidden_states(fast_tok):
    from sa_moe.plugins.speech.tts import EspeakSynthesizer

    system = make_system(fast_tok)
    system.tokenizers["text"] = system.modalities["text"].tokenizer
    _always_cancel(system)
    tts = EspeakSynthesizer(cache=False)
    calls = []

    def speak(words, hidden):
        calls.append((words, tuple(hidden.shape)))
        return tts.synthesize(words, seed=0)

    s = DuplexSession(system, max_action_tokens=4, speech_output=speak)
    it = s.step(next(blocks(1))).items[0]
    n_words = len(system.tokenizers["text"].encode("Action Cancelled"))
    assert calls == [("Action Cancelled", (n_words, 64))]
    assert it.audio is not None and it.audio.ndim == 1 and len(it.audio) > 8000  # > 0.5 s
    assert torch.count_nonzero(it.hidden.abs().sum(1)) == n_words  # every word has its state
