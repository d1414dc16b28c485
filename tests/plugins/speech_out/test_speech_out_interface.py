"""The speech-output contract: budget per block, carried backlog, items, the session hook."""

import numpy as np
import pytest
import torch

from sa_moe.errors import SaMoeError
from sa_moe.plugins.speech_out import SpeechOutput, SpeechOutputError, place_chunks


class CountingOutput(SpeechOutput):
    """Queues one unit per word (each unit: a constant of its index) - no synthesis at all."""

    name = "counting"

    def _new_item(self, item):
        return {"queue": [], "said": 0, "item": item}

    def _enqueue(self, st, hidden, text_ids, words):
        n = len(words.split()) if words else len(hidden)
        st["queue"] += list(range(st["said"], st["said"] + n))
        st["said"] += n
        return n

    def _pending(self, st):
        return len(st["queue"])

    def _speak(self, st, n):
        units, st["queue"] = st["queue"][:n], st["queue"][n:]
        return np.repeat(np.asarray(units, np.float32), self.samples_per_unit)


def test_budget_is_whole_units_per_block():
    so = CountingOutput()
    assert (so.sample_rate, so.unit_rate, so.samples_per_unit) == (16000, 25.0, 640)
    assert so.units_per_block == 25
    so.start(1, block_seconds=0.48)
    assert so.units_per_block == 12  # 25 * 0.48 = 12, not 11.99
    with pytest.raises(SpeechOutputError, match="at least 0.04 s"):
        so.start(1, block_seconds=0.01)
    with pytest.raises(SpeechOutputError, match="whole number"):
        CountingOutput(sample_rate=16000, unit_rate=24.0)


def test_units_beyond_the_budget_carry_over_and_are_reported():
    so = CountingOutput()
    so.start(1)
    w = so.step(words=" ".join(["w"] * 60))  # 60 units against 25 per block
    assert len(w) == 25 * 640 and so.backlog() == 35
    r = so.reports[0]
    assert (r.new_units, r.spoken_units, r.backlog) == (60, 25, 35)
    w2 = so.step(words="a b")  # new words queue behind the backlog
    assert so.reports[0].new_units == 2 and so.backlog() == 35 + 2 - 25
    assert w2[0] == 25 and w2[-1] == 49  # units in order, none lost or repeated
    w3 = so.step(None)  # a silent block drains
    assert len(w3) == 12 * 640 and so.backlog() == 0 and w3[-1] == 61
    assert len(so.step(None)) == 0 and so.reports[0].spoken_units == 0


def test_items_are_independent_and_bounded():
    so = CountingOutput()
    so.start(2)
    so.step(words="a b c", item=1)
    assert (so.backlog(0), so.backlog(1)) == (0, 0)
    so.step(words=" ".join(["x"] * 30), item=0)
    assert (so.backlog(0), so.backlog(1)) == (5, 0)
    with pytest.raises(SpeechOutputError, match="item 2 is outside the stream of 2"):
        so.step(words="a", item=2)
    assert isinstance(SpeechOutputError("x"), SaMoeError)


def test_reset_and_flush():
    so = CountingOutput()
    so.start(1)
    so.step(words=" ".join(["w"] * 40))
    assert len(so.flush()) == 15 * 640 and so.backlog() == 0
    so.step(words=" ".join(["w"] * 40))
    so.reset()
    assert so.backlog() == 0 and so.batch == 1


def test_the_session_hook_is_a_step_of_one_item():
    so = CountingOutput()
    w = so("hello there world", torch.zeros(3, 8))  # started on first use
    assert so.batch == 1 and len(w) == 3 * 640
    so.start(2)
    w1 = so("hello", torch.zeros(1, 8), item=1)
    assert len(w1) == 640 and so.backlog(0) == 0
    with pytest.raises(SpeechOutputError, match="item 2, but the stream has 2 item"):
        so("hello", torch.zeros(1, 8), item=2)


def test_place_chunks_puts_blocks_at_their_times():
    track = place_chunks([(1.0, np.ones(4, np.float32)), (2.0, np.full(2, 2.0, np.float32))], 4)
    assert track.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2]
    assert len(place_chunks([], 16000, seconds=1.0)) == 16000
