import json
import struct

from sa_moe.serve import protocol as P

from .conftest import blocks_of, bye, connect, receive_until


def is_type(kind):
    return lambda m: isinstance(m, dict) and m.get("type") == kind


def test_audio_blocks_in_words_frames_and_voice_out(client, demo, speech):
    with connect(client) as ws:
        ready = json.loads(ws.receive_text())
        assert ready["type"] == "ready" and ready["block_seconds"] == 1.0
        assert ready["voice"] and ready["tasks"][0]["suite"] == "spatial" and ready["asr"] is None
        ws.send_text(json.dumps({"type": "start", "mic": True, "task": 0, "seed": 0}))
        got = receive_until(ws, lambda m: isinstance(m, bytes) and m[0] == P.KIND_WRIST)
        ep = next(m for m in got if is_type("episode")(m))
        assert ep["instruction"] and ep["seed"] == 0
        n = 8
        got = []
        for i, chunk in enumerate(blocks_of(speech, n)):  # as the page does: a block when full
            ws.send_bytes(P.encode_audio(i * 16000, chunk))
            got += receive_until(ws, is_type("env"))
        blocks = [m for m in got if is_type("block")(m)]
        assert [b["block"] for b in blocks] == list(range(n))
        # the spoken blocks reached the model whole: nothing filled, nothing late
        assert [b["filled"] for b in blocks] == [0] * n, blocks
        assert blocks[-1]["audio_in"]["received"] == n * 16000
        assert blocks[-1]["audio_in"]["late"] == 0
        assert "<speech>" in blocks[0]["heard"] and blocks[-1]["heard"] == []
        # each block answered (how fast: benchmarks/serve.py, not a timed test)
        assert all(0 < b["answer_ms"] < 10_000 and b["latency_ms"]["prefill"] > 0 for b in blocks)
        frames = [m for m in got if isinstance(m, bytes)]
        front = [f for f in frames if f[0] == P.KIND_FRONT]
        assert len(front) == n and front[0][5:7] == b"\xff\xd8"  # a JPEG per block
        voice = [f for f in frames if f[0] == P.KIND_AUDIO]
        said = [b["said"] for b in blocks if b["said"]]
        assert said and voice  # its words, spoken by its voice, per block
        (block,) = struct.unpack_from("<I", voice[0], 1)
        assert blocks[block]["said"] and len(voice[0]) > 1000
        # save: the same files as sa-moe run, in the server's directory
        ws.send_text(json.dumps({"type": "save"}))
        saved = receive_until(ws, is_type("saved"))[-1]
        assert {"episode.json", "timeline.png", "front.gif", "episode.mp4"} <= set(saved["files"])
        rec = json.loads((demo.out_dir / "episodes" / saved["name"] / "episode.json").read_text())
        assert len(rec["blocks"]) >= n and rec["blocks"][0]["heard"] == ["<speech>"]
        assert rec["task"].startswith("spatial/") and "answer_ms_p90" in rec["latency"]
        assert rec["format"] == "sa-moe.run-episode/1" and rec["experiment"] == "ellsa"
        assert rec["checkpoint"] == "none" and rec["suite"] == "spatial" and rec["seed"] == 0
        bye(ws)


def test_typed_words_are_spoken_into_the_stream(client):
    with connect(client) as ws:
        ws.receive_text()
        ws.send_text(json.dumps({"type": "start", "mic": False, "task": 3, "seed": 2}))
        ep = receive_until(ws, is_type("episode"))[-1]
        assert ep["task"] == 3 and ep["seed"] == 2
        ws.send_text(json.dumps({"type": "text", "text": "What are you holding?"}))
        got = receive_until(ws, lambda m: is_type("block")(m) and m["heard"])
        assert got[-1]["heard"] == ["What are you holding?"]
        ws.send_text(json.dumps({"type": "reset", "task": 0, "seed": 1}))
        ep = receive_until(ws, is_type("episode"))[-1]
        assert ep["task"] == 0 and ep["seed"] == 1 and ep["name"].startswith("spatial/")
        assert receive_until(ws, is_type("block"))[-1]["block"] == 0  # a new episode
        bye(ws)


def test_a_mic_that_opens_late_is_heard_from_the_next_block(client, speech, monkeypatch):
    """The page counts its samples from its first; when the mic opens after the server has
    paced blocks of silence, its first block lands on the next unplayed block, not in the past
    (where every sample would be dropped as late, for the rest of the visit)."""
    from sa_moe.serve import app

    monkeypatch.setattr(app, "FIRST_AUDIO_WAIT_S", 0.2)
    with connect(client) as ws:
        ws.receive_text()
        ws.send_text(json.dumps({"type": "start", "mic": True, "task": 0, "seed": 0}))
        got = receive_until(ws, lambda m: is_type("block")(m) and m["block"] == 1)
        silent = [m for m in got if is_type("block")(m)]
        assert [b["filled"] for b in silent] == [16000, 16000]  # paced without the mic
        got = []
        for i, chunk in enumerate(blocks_of(speech, 3)):  # the page's own count starts at 0
            ws.send_bytes(P.encode_audio(i * 16000, chunk))
            got += receive_until(ws, is_type("block"))
        blocks = [m for m in got if is_type("block")(m)]
        assert [b["block"] for b in blocks][-1] >= 4
        heard = [b for b in blocks if b["filled"] == 0]
        assert len(heard) >= 2 and "<speech>" in heard[0]["heard"], blocks
        assert blocks[-1]["audio_in"]["late"] == 0 and blocks[-1]["audio_in"]["received"] == 48000
        bye(ws)
