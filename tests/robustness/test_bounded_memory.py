"""The re-prefill backend keeps what its context reads, nothing more (finding 7): a windowed
segment's content is forgotten once its window has passed, with the same outputs as keeping it.
The long run (RSS and block time over hundreds of blocks) is ``benchmarks/soak.py``."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def system():
    from sa_moe.builders import ellsa

    return ellsa()


def _blocks(n):
    rng = np.random.default_rng(1)
    keys = ("agentview_image", "robot0_eye_in_hand_image")
    for k in range(n):
        audio = (rng.standard_normal(16000) * (0.1 if k % 3 == 0 else 0.0)).astype(np.float32)
        yield audio, {c: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for c in keys}


def test_reprefill_forgets_what_the_history_windows_dropped(system):
    from sa_moe.runtime import BlockInput, DuplexSession
    from sa_moe.runtime.backends import ReprefillBackend

    class KeepAll(ReprefillBackend):
        def forget(self, history, block):
            return None

    kept = DuplexSession(system, backend="reprefill", max_action_tokens=4)
    kept.backend = KeepAll(kept)
    lean = DuplexSession(system, backend="reprefill", max_action_tokens=4)
    n = 6
    for audio, obs in _blocks(n):
        a = kept.step(BlockInput(audio, obs)).items[0]
        b = lean.step(BlockInput(audio, obs)).items[0]
        assert {k: d.ids for k, d in a.outputs.items()} == {k: d.ids for k, d in b.outputs.items()}
    snap = lean.snapshot()
    history = lean.state.events[0]
    assert len(history) == n
    windowed = [s.name for s in system.layout.segments if s.history is not None]
    assert windowed == ["image_front", "image_wrist", "action_out"]
    lean.step(BlockInput(*next(_blocks(1))))  # block n: blocks <= n - 2 leave the windows
    history = lean.state.events[0]
    for k, ev in enumerate(history):
        gone = k <= n - 2
        assert all((name not in ev.content) == gone for name in windowed), k
        assert "speech_in" in ev.content and "text_out" in ev.content  # history: all
    # the snapshot taken before still holds its blocks' content (events are replaced, not edited)
    assert all("image_front" in ev.content for ev in snap[0].events[0][n - 2 :])


def test_a_context_cap_makes_reprefill_forget_speech_and_text_too(system):
    """``context_blocks``: the re-prefill backend forgets every segment's content the cap has
    passed (speech and text have no window of their own), so its history stays bounded."""
    from sa_moe.runtime import BlockInput, DuplexSession

    s = DuplexSession(system, backend="reprefill", max_action_tokens=4, context_blocks=2)
    for audio, obs in _blocks(6):
        s.step(BlockInput(audio, obs))
    history = s.state.events[0]
    for k, ev in enumerate(history):
        assert ("speech_in" in ev.content) == (k >= 4), k  # forgotten while block 5 was built
        assert ("text_out" in ev.content) == (k >= 4), k
