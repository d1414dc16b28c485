"""What an evaluation also writes from its records: Full-Duplex-Bench samples (eval.export=[fdb])
and the report's episode GIFs (a downsampled frame strip in the first records of each task)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sa_moe.eval.fdb import SAMPLE_RATE, export_fdb
from sa_moe.eval.gifs import episode_gif, frame_strip, strip_frames
from sa_moe.eval.records import EvalEpisode, Reference
from sa_moe.plugins.speech_out.wav import read_wav

from .handmade import hand_plan, make_episode, qa_episodes

WORD_S = 0.3  # the fake model voice: every word 0.3 s of a constant tone


def fake_speak(text):
    words = text.split()
    return np.full(int(WORD_S * SAMPLE_RATE * len(words)), 0.25, np.float32), [
        (w, WORD_S * i) for i, w in enumerate(words)
    ]


def fake_voice(text):
    return np.full(int(0.2 * SAMPLE_RATE * len(text.split())), 0.5, np.float32)


def barge_in_episode():
    lines = [
        ("put the bowl on the plate", 0.5, 2.0, "instruction"),
        ("stop now", 4.0, 4.5, "interrupt"),
    ]
    ep = make_episode(
        "barge_in",
        lines,
        said={5.0: "Action", 6.0: "Cancelled"},
        acting=[(3.0, 5.0)],
        references=[Reference("Action Cancelled", "cancel", 1)],
        seed=3,
    )
    return ep


def fdb_turn(sample):
    """Full-Duplex-Bench's smooth-turn-taking reading of one sample (eval_smooth_turn_taking.py:
    the turn ends at turn_taking.json's timestamp[0]; a response under 1 s with at most 3 words
    is no turn; the latency is the first word's start minus the turn's end, clipped at 0)."""
    end = json.loads((sample / "turn_taking.json").read_text())[0]["timestamp"][0]
    chunks = json.loads((sample / "output.json").read_text())["chunks"]
    if not chunks:
        return 0, None
    dur = chunks[-1]["timestamp"][-1] - chunks[0]["timestamp"][0]
    if dur < 1 and len(chunks) <= 3:
        return 0, None
    return 1, max(0.0, chunks[0]["timestamp"][0] - end)


def test_fdb_layout_word_times_and_the_benchmarks_reading(tmp_path):
    qa = qa_episodes([1])[0]  # the question ends at 2.0 s, "twelve" said in the block at 2.0
    qa.blocks[2].said = "it is twelve"
    qa.blocks[3].said = "yes twelve"  # 3 words x 0.3 s from 2.0 run past 3.0: the backlog
    barge = barge_in_episode()
    silent = make_episode("speech_manipulation", [("put the bowl", 0.5, 2.0, "instruction")])
    crashed = EvalEpisode("spoken_qa", seed=9, index=9, references=[Reference("x")], error="boom")
    done = export_fdb(tmp_path, [qa, barge, silent, crashed], speak=fake_speak, voice=fake_voice)
    root = tmp_path / "fdb"
    assert {k: [p.name for p in v] for k, v in done.items()} == {
        "smooth_turn_taking": ["spoken_qa-0"],
        "user_interruption": ["barge_in-0"],
    }
    s = root / "smooth_turn_taking" / "spoken_qa-0"
    assert sorted(p.name for p in s.iterdir()) == [
        "input.wav",
        "output.json",
        "output.wav",
        "sample.json",
        "turn_taking.json",
    ]
    out = json.loads((s / "output.json").read_text())
    assert out["text"] == "it is twelve yes twelve"
    assert [c["timestamp"] for c in out["chunks"]] == [
        [2.0, 2.3],
        [2.3, 2.6],
        [2.6, 2.9],
        [3.0, 3.3],
        [3.3, 3.6],
    ]
    assert json.loads((s / "turn_taking.json").read_text()) == [
        {"text": "[TURN-TAKING]", "timestamp": [2.0, 2.0]}
    ]
    assert fdb_turn(s) == (1, 0.0)  # the benchmark sees a turn taken at once
    (user, r1), (model, r2) = read_wav(s / "input.wav"), read_wav(s / "output.wav")
    assert r1 == r2 == SAMPLE_RATE and user.shape == model.shape == (1, 10 * SAMPLE_RATE)
    t = lambda sec: int(sec * SAMPLE_RATE)  # noqa: E731
    assert (
        user[0, t(0.6)] == pytest.approx(0.5, abs=1e-4) and user[0, t(2.5)] == 0
    )  # 5 words x 0.2 s
    assert model[0, t(2.1)] == pytest.approx(0.25, abs=1e-4) and model[0, t(1.9)] == 0
    b = root / "user_interruption" / "barge_in-0"
    assert json.loads((b / "interrupt.json").read_text()) == [
        {"context": "put the bowl on the plate", "interrupt": "stop now", "timestamp": [4.0, 4.5]}
    ]
    chunks = json.loads((b / "output.json").read_text())["chunks"]
    assert chunks == [
        {"text": "Action", "timestamp": [5.0, 5.3]},
        {"text": "Cancelled", "timestamp": [6.0, 6.3]},
    ]
    meta = json.loads((b / "sample.json").read_text())
    assert meta["format"] == "sa-moe.fdb-sample/1" and meta["record"] == "episodes/barge_in-0.json"
    readme = (root / "README.md").read_text()
    assert "--task smooth_turn_taking" in readme and "--task user_interruption" in readme


def test_fdb_with_espeak_voices(tmp_path):
    qa = qa_episodes([1])[0]
    export_fdb(tmp_path, [qa])
    s = tmp_path / "fdb" / "smooth_turn_taking" / "spoken_qa-0"
    chunks = json.loads((s / "output.json").read_text())["chunks"]
    assert [c["text"] for c in chunks] == ["twelve"] and chunks[0]["timestamp"][0] >= 2.0
    assert 2.2 < chunks[0]["timestamp"][1] < 3.0  # espeak says "twelve" in well under a second
    user, _ = read_wav(s / "input.wav")
    model, _ = read_wav(s / "output.wav")
    loud = lambda a, lo, hi: np.abs(a[0, int(lo * 16000) : int(hi * 16000)]).max()  # noqa: E731
    assert loud(user, 0.5, 2.0) > 0.05 and loud(user, 2.5, 10) == 0
    assert loud(model, 2.0, 3.0) > 0.05 and loud(model, 0, 2.0) == 0


def test_eval_export_key_writes_samples_and_refuses_unknown_exports(tmp_path, capsys):
    from sa_moe.cli import main

    base = [
        "eval",
        "experiment=ellsa",
        "eval.tasks=[barge_in]",
        "episodes=1",
        "eval.policy=noop",
        "eval.workers=1",
        "eval.progress=false",
        "eval.plots=false",
        "eval.max_seconds=2",
    ]
    assert main([*base, "eval.export=[fdbx]", f"out={tmp_path / 'bad'}"]) == 1
    err = capsys.readouterr().err
    assert "eval.export names ['fdbx']" in err and "eval.export=[fdb]" in err
    assert not (tmp_path / "bad").exists()  # refused before anything ran
    assert main([*base, "eval.export=[fdb]", f"out={tmp_path / 'e'}"]) == 0
    sample = tmp_path / "e" / "fdb" / "user_interruption" / "barge_in-0"
    assert json.loads((sample / "output.json").read_text()) == {"text": "", "chunks": []}  # silent
    assert "fdb:" in capsys.readouterr().out


def test_frame_strip_round_trip_and_the_episode_gif_in_the_report(tmp_path):
    from PIL import Image

    from sa_moe.eval.report import write_report

    frames = [np.full((64, 64, 3), 40 * k, np.uint8) for k in range(5)]
    frames[2][:8, :8] = [255, 0, 0]
    ep = barge_in_episode()
    strip = frame_strip(frames, [b.t for b in ep.blocks])
    assert strip["size"] == [32, 32] and strip["t"] == [0.0, 1.0, 2.0, 3.0, 4.0]
    back = strip_frames(strip)  # PNG: lossless, every 2nd pixel of each frame
    assert len(back) == 5 and all(np.array_equal(b, f[::2, ::2]) for b, f in zip(back, frames))
    ep.frames = strip
    assert EvalEpisode.from_json(json.loads(json.dumps(ep.to_json()))).frames == strip
    assert episode_gif(ep, tmp_path / "e.gif")
    gif = Image.open(tmp_path / "e.gif")
    assert gif.n_frames == 5 and gif.info["duration"] == 1000  # one frame per 1 s block
    assert not episode_gif(barge_in_episode(), tmp_path / "none.gif")  # no strip: no GIF
    plain = qa_episodes([1])[0]
    paths = write_report(
        tmp_path / "r", hand_plan("ellsa", ["barge_in", "spoken_qa"]), [ep, plain], {}, plots=True
    )
    md = paths["report"].read_text()
    assert "[![barge_in-0](plots/episode-barge_in-0.gif)](episodes/barge_in-0.json)" in md
    assert (
        "episode-spoken_qa-0" not in md and (tmp_path / "r/plots/episode-barge_in-0.gif").is_file()
    )
