"""The espeak-ng cascade baseline: the words of each block, within the budget, backlog drained."""

import numpy as np
import pytest

from sa_moe.plugins.speech_out.cascade import EspeakCascade


@pytest.fixture(scope="module")
def cascade(tmp_path_factory):
    so = EspeakCascade(cache=False)
    return so


def test_cascade_speaks_each_blocks_words_within_the_budget(cascade):
    cascade.start(1)
    first = cascade.step(words="The capital of France is Paris, a city")
    assert len(first) == 25 * 640 and np.abs(first).max() > 0.05
    backlog = cascade.backlog()
    assert backlog > 0 and cascade.reports[0].new_units == 25 + backlog
    rest = []
    while cascade.backlog():
        rest.append(cascade.step(None))
    assert all(len(w) <= 25 * 640 for w in rest)
    spoken = np.concatenate([first, *rest])
    whole = cascade._trim(
        cascade.voice.synthesize("The capital of France is Paris, a city", cascade.speaker)
    )
    assert np.array_equal(spoken[: len(whole)], whole)  # nothing lost, nothing repeated
    assert not np.any(spoken[len(whole) :])  # the last unit padded with silence


def test_cascade_short_blocks_and_silence(cascade):
    cascade.start(1, block_seconds=0.48)
    w = cascade.step(words="Yes.")
    assert 0 < len(w) <= 12 * 640 and len(w) % 640 == 0
    assert len(cascade.step(None)) == 640 * cascade.reports[0].spoken_units
    assert len(cascade.step(words="   ")) == 0 and cascade.reports[0].new_units == 0
