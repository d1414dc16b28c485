import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sa_moe.plugins.action import FastActionTokenizer
from sa_moe.plugins.action.vocab import FastVocabMapping
from sa_moe.sequence import (
    BlockEvents,
    BlockParser,
    EpisodeTimeline,
    SequenceBuilder,
    dummy_action_ids,
    layout_048s,
    layout_1s,
)
from sa_moe.sequence import tokens as tk

from .conftest import attach_dict


def smooth_chunks(n, T=10, D=7, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, T)[None, :, None]
    a = rng.uniform(-0.5, 0.5, (n, 1, D))
    b = rng.uniform(-0.4, 0.4, (n, 1, D))
    return a + b * np.sin(2 * np.pi * t + rng.uniform(0, 6.3, (n, 1, D)))


@pytest.fixture(scope="module")
def fast():
    chunks = np.concatenate([smooth_chunks(300), np.tile([0, 0, 0, 0, 0, 0, -1.0], (20, 10, 1))])
    tok = FastActionTokenizer.fit(chunks, scale=10, vocab_size=256)
    # ELLSA's mapping: expert id = last_id - fast_id, just below the action expert's specials
    return tok, FastVocabMapping.last_id_minus(1999, tok.vocab_size)


@pytest.fixture(scope="module")
def setup(fast):
    tok, amap = fast
    lay = layout_1s()
    table = attach_dict(lay)
    parser = BlockParser(lay, table, action_tokenizer=tok, action_map=amap)
    return lay, table, parser, tok, amap


def ids(table, expert, *tokens):
    return [table.id(expert, t) if isinstance(t, str) else t for t in tokens]


def test_clean_text_and_action(setup):
    lay, table, parser, tok, amap = setup
    chunk = smooth_chunks(1, seed=5)[0]
    act = amap.to_expert(tok.encode(chunk))
    r = parser.parse(
        ids(table, "speech", 5, 6, 7, tk.TEXT_END),
        ids(table, "action", *act, tk.ACTION_END),
        block=3,
    )
    assert r.ok and r.problems == [] and r.block == 3
    assert r.text_ids == (5, 6, 7) and not r.is_silence and not r.answer_ended
    assert r.action_ids == tuple(act) and r.fast_ids == tuple(tok.encode(chunk))
    assert r.actions.shape == (10, 7)
    np.testing.assert_allclose(r.actions, tok.decode(tok.encode(chunk), 10, 7))
    assert np.abs(r.actions - chunk).max() < 0.1  # FAST's quantisation error at scale 10


def test_silence_and_answer_end(setup):
    _, table, parser, *_ = setup
    r = parser.parse(ids(table, "speech", tk.TEXT_START, tk.SILENCE, tk.TEXT_END))
    assert r.ok and r.is_silence and r.text_ids == () and not r.answer_ended and r.actions is None
    r = parser.parse(ids(table, "speech", 9, tk.SILENCE, tk.TEXT_END))
    assert r.ok and r.text_ids == (9,) and r.answer_ended and not r.is_silence


def test_malformed_text_is_reported_not_raised(setup):
    _, table, parser, *_ = setup
    r = parser.parse(ids(table, "speech", 5, 6))
    assert r.text_ids == (5, 6) and r.problems == ["text: missing <|text_end|> after 2 id(s)"]
    r = parser.parse(ids(table, "speech", 5, tk.TEXT_END, 7, 8))
    assert r.problems == ["text: 2 id(s) after <|text_end|> ignored"]
    r = parser.parse(ids(table, "speech", 5, tk.SPEECH_START, 6, tk.TEXT_END))
    assert r.text_ids == (5, 6) and r.problems == [
        "text: unexpected special token <|speech_start|> dropped"
    ]
    r = parser.parse(ids(table, "speech", *range(9), tk.TEXT_END))
    assert r.problems == ["text: 9 tokens exceed the budget of 8"]
    r = parser.parse(ids(table, "speech", 5, tk.SILENCE, 6, tk.TEXT_END))
    assert r.text_ids == (5,) and r.problems == ["text: 1 id(s) after <|silence|> ignored"]
    r = parser.parse(ids(table, "speech", tk.TEXT_END))
    assert r.is_silence and r.problems == [
        "text: empty segment (neither ids nor <|silence|>); read as silence"
    ]


def test_malformed_actions_are_reported_not_raised(setup):
    _, table, parser, tok, amap = setup
    good = amap.to_expert(tok.encode(smooth_chunks(1, seed=2)[0]))
    r = parser.parse(None, [*good, 123, table.id("action", tk.ACTION_END)])
    assert r.problems == [
        f"action: id 123 outside FAST range [{amap.first_id}, {amap.last_id}] dropped"
    ]
    assert r.action_ids == tuple(good) and r.actions is not None
    r = parser.parse(None, list(good))
    assert r.problems == [f"action: missing <|action_end|> after {len(good)} id(s)"]
    assert r.actions.shape == (10, 7)
    r = parser.parse(None, [table.id("action", tk.ACTION_END)])
    assert r.actions is None and r.problems == ["action: no FAST ids to decode"]
    # a truncated chunk decodes (zero-padded high frequencies) and says so
    r = parser.parse(None, [*good[:2], table.id("action", tk.ACTION_END)])
    assert r.actions.shape == (10, 7)
    assert len(r.problems) == 1 and r.problems[0].startswith("action: malformed FAST ids (")
    assert r.problems[0].endswith("coefficients for a [10, 7] chunk (need 70)); decoded leniently")


def test_decoder_exceptions_become_problems(setup):
    lay, table, _, _, amap = setup

    class Exploding:
        def decode(self, ids, time_horizon, action_dim):
            raise RuntimeError("U+FFFD")

    parser = BlockParser(lay, table, action_tokenizer=Exploding(), action_map=amap)
    r = parser.parse(None, [amap.last_id, table.id("action", tk.ACTION_END)])
    assert r.actions is None and r.problems == ["action: decode failed: RuntimeError: U+FFFD"]
    with pytest.raises(ValueError, match="needs action_map"):
        BlockParser(lay, table, action_tokenizer=Exploding())


def test_dummy_action_ids_decode_to_the_dummy_action(setup):
    lay, _, parser, tok, amap = setup
    seg = lay.segment("action_out")
    dummy = dummy_action_ids(seg, tok.encode, amap.to_expert)
    r = parser.parse(None, [*dummy, parser.token_ids.id("action", tk.ACTION_END)])
    assert r.ok
    np.testing.assert_allclose(r.actions, np.tile([0, 0, 0, 0, 0, 0, -1.0], (10, 1)), atol=0.06)


# -- builder -> parser round trip ----------------------------------------------------------------
@st.composite
def timelines(draw, fast_range, text_budget):
    lo, hi = fast_range
    n = draw(st.integers(1, 5))
    blocks = []
    for _ in range(n):
        text = draw(st.lists(st.integers(0, 999), max_size=text_budget))
        silence = len(text) < text_budget and draw(st.booleans())
        action = draw(st.one_of(st.none(), st.lists(st.integers(lo, hi), min_size=1, max_size=12)))
        images = {
            k: draw(st.lists(st.integers(0, 1700), max_size=4))
            for k in ("image_front", "image_wrist")
            if draw(st.booleans())
        }
        blocks.append(
            BlockEvents(speech=draw(st.integers(0, 5 if text_budget == 8 else 2)), images=images,
                        text_ids=text, silence=silence, action_ids=action)
        )  # fmt: skip
    prompt = draw(st.one_of(st.none(), st.lists(st.integers(0, 999), max_size=4)))
    return EpisodeTimeline(blocks, prompt_ids=prompt)


@pytest.mark.parametrize("preset", [layout_1s, layout_048s])
def test_round_trip_builder_to_parser(fast, preset):
    tok, amap = fast
    lay = preset()
    table = attach_dict(lay)
    seg = lay.segment("action_out")
    dummy = dummy_action_ids(seg, tok.encode, amap.to_expert)
    builder = SequenceBuilder(lay, table, fill_ids={"action_out": dummy}, apply_history=False)
    windowed_builder = SequenceBuilder(lay, table, fill_ids={"action_out": dummy})
    parser = BlockParser(lay, table, action_tokenizer=tok, action_map=amap)

    @settings(
        max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
    )
    @given(timelines((amap.first_id, amap.last_id), lay.segment("text_out").budget))
    def check(tl):
        batch = builder.build(tl)
        row = batch.input_ids[0]
        for b, ev in enumerate(tl.blocks):
            s, e = batch.spans[(0, b, "text_out")]
            a0, a1 = batch.spans[(0, b, "action_out")]
            r = parser.parse(row[s:e].tolist(), row[a0:a1].tolist(), block=b)
            assert r.text_ids == ev.text_ids
            assert r.is_silence == (not ev.text_ids)
            assert r.answer_ended == (bool(ev.text_ids) and ev.silence)
            want = ev.action_ids if ev.action_ids is not None else tuple(dummy)
            assert r.action_ids == want
            np.testing.assert_array_equal(r.fast_ids, amap.to_fast(np.array(want)))
            assert r.actions.shape == (seg.budget, 7)
            np.testing.assert_allclose(r.actions, tok.decode(list(r.fast_ids), seg.budget, 7))
            assert all(p.startswith("action: malformed FAST ids") for p in r.problems), r.problems
        # labels: targets exactly at output rows, equal to the next input id
        pos = (batch.labels[0] != -100).nonzero().flatten()
        assert torch.equal(batch.labels[0, pos], row[pos + 1])
        assert set(batch.segment_ids[0, pos].tolist()) <= {
            lay.tag("text_out"),
            lay.tag("action_out"),
        }
        valid = batch.position_ids[0][batch.attention_mask[0].bool()]
        assert torch.equal(valid, torch.arange(batch.length))
        # with history windows: fewer rows, the same positions, still strictly increasing
        windowed = windowed_builder.build(tl)
        pos = windowed.position_ids[0]
        assert bool((pos[1:] > pos[:-1]).all()) and bool(torch.isin(pos, valid).all())
        assert torch.equal(windowed.input_ids[0], row[pos])

    check()
