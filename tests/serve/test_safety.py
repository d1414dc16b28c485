import json

import numpy as np
import pytest
from starlette.websockets import WebSocketDisconnect

from sa_moe.serve import protocol as P
from sa_moe.serve.pacing import MicInput, StreamClock, TypedSpeech
from sa_moe.serve.settings import ServeConfigError, serve_settings

from .conftest import bye, connect, receive_until


def test_a_second_visitor_gets_busy_and_the_first_keeps_going(client):
    with connect(client) as first:
        assert json.loads(first.receive_text())["type"] == "ready"
        with connect(client) as second:
            busy = json.loads(second.receive_text())
            assert busy["type"] == "busy" and "busy" in busy["message"]
            with pytest.raises(WebSocketDisconnect) as closed:
                second.receive_text()
            assert closed.value.code == P.CLOSE_BUSY
        page = client.get("/", headers={"host": "127.0.0.1:8765"})
        assert page.status_code == 503 and "busy" in page.text
        first.send_text(json.dumps({"type": "start", "mic": False, "task": 0, "seed": 0}))
        assert receive_until(first, lambda m: isinstance(m, dict) and m["type"] == "episode")
        bye(first)
    assert client.get("/", headers={"host": "127.0.0.1:8765"}).status_code == 200


@pytest.mark.parametrize(
    "bad",
    [
        "not json",
        json.dumps({"type": "rm -rf"}),
        json.dumps({"type": "reset", "task": 10**6}),
        json.dumps({"type": "start", "mic": "yes"}),
        b"\x00\x01\x02",
    ],  # fmt: skip
)
def test_a_malformed_message_closes_that_connection_only(client, bad):
    with connect(client) as ws:
        ws.receive_text()
        if isinstance(bad, bytes):
            ws.send_text(json.dumps({"type": "start", "mic": True}))
            ws.send_bytes(bad)
        else:
            ws.send_text(bad)
        got = receive_until(ws, lambda m: isinstance(m, dict) and m.get("type") == "<closed>")
        err = next(m for m in got if isinstance(m, dict) and m["type"] == "error")
        assert err["fatal"] and got[-1]["code"] in (P.CLOSE_MALFORMED, P.CLOSE_POLICY)
    with connect(client) as ws:  # the server goes on serving the next visitor
        assert json.loads(ws.receive_text())["type"] == "ready"
        bye(ws)


def test_oversized_and_too_many_messages_are_refused(client):
    with connect(client) as ws:
        ws.receive_text()
        ws.send_text(json.dumps({"type": "start", "mic": True}))
        ws.send_bytes(P.encode_audio(0, np.zeros(5 * 16000, np.float32)))  # 5 s in one frame
        got = receive_until(ws, lambda m: isinstance(m, dict) and m.get("type") == "<closed>")
        assert got[-1]["code"] == P.CLOSE_POLICY
    with connect(client) as ws:
        ws.receive_text()
        ws.send_text(json.dumps({"type": "text", "text": "x" * 500}))
        got = receive_until(ws, lambda m: isinstance(m, dict) and m.get("type") == "<closed>")
        assert got[-1]["code"] == P.CLOSE_POLICY


def test_a_foreign_origin_or_host_is_refused(client):
    for kw in ({"origin": "http://evil.example"}, {"host": "evil.example:8765",
                                                  "origin": "http://evil.example:8765"}):  # fmt: skip
        with pytest.raises(WebSocketDisconnect) as refused, connect(client, **kw) as ws:
            ws.receive_text()
        assert refused.value.code == P.CLOSE_POLICY
    assert client.get("/", headers={"host": "evil.example:8765"}).status_code == 400


def test_a_non_local_bind_needs_the_flag_and_a_token(demo):
    with pytest.raises(ServeConfigError, match="allow_remote"):
        serve_settings({"host": "0.0.0.0", "port": 8765}, environ={})
    s = serve_settings({"host": "0.0.0.0", "port": 8765, "allow_remote": True}, environ={})
    assert s.token and s.token_generated and f"token={s.token}" in s.url()
    with pytest.raises(ServeConfigError, match="16 printable"):
        serve_settings({"host": "0.0.0.0", "allow_remote": True, "token": "short", "port": 1})
    from starlette.testclient import TestClient

    from sa_moe.serve.app import create_app

    local = demo.settings
    demo.settings = s
    try:
        with TestClient(create_app(demo), base_url="http://10.1.2.3:8765") as c:
            host = {"host": "10.1.2.3:8765"}
            assert c.get("/", headers=host).status_code == 401
            assert c.get(f"/?token={s.token}", headers=host).status_code == 200
            origin = "http://10.1.2.3:8765"
            with (
                pytest.raises(WebSocketDisconnect),
                connect(c, host=host["host"], origin=origin) as ws,
            ):
                ws.receive_text()
            with connect(c, host=host["host"], origin=origin, path=f"/ws?token={s.token}") as ws:
                assert json.loads(ws.receive_text())["type"] == "ready"
                bye(ws)
    finally:
        demo.settings = local


def test_mic_input_fills_missing_and_counts_late_audio():
    mic = MicInput(block_n=100, max_ahead=2)
    mic.add(0, np.ones(60, np.float32), now=1.0)
    assert not mic.ready(0)
    chunk, filled, done = mic.take(0)  # the deadline: 40 samples never came
    assert filled == 40 and done is None and chunk[:60].all() and not chunk[60:].any()
    mic.add(60, np.ones(40, np.float32), now=2.0)  # they arrive late: dropped, counted
    mic.add(100, np.ones(100, np.float32), now=2.0)
    assert mic.ready(1) and mic.take(1)[1:] == (0, 2.0)
    mic.add(500, np.ones(10, np.float32), now=3.0)  # blocks ahead: dropped
    c = mic.counts
    assert (c.late, c.filled, c.filled_blocks, c.ahead, c.received) == (40, 40, 1, 10, 210)


def _paced(latency, blocks=12, grace=0.3):
    """The app's pacing, simulated: the page sends block k at (k + 1) s + latency(k); the pacer
    plays block k when it is complete or at its deadline. Returns each block's filled samples."""
    B = 100
    mic, clock = MicInput(block_n=B), StreamClock(1.0, sample_rate=B)
    arrivals = [((k + 1) + latency(k), k) for k in range(blocks)]
    filled, k, pending = [], 0, sorted(arrivals)
    while k < blocks:
        t_arrive, j = pending[0] if pending else (float("inf"), -1)
        deadline = clock.deadline(k, grace) if clock.t0 is not None else float("inf")
        if mic.ready(k) or deadline <= t_arrive:  # play block k (as the pacer: ready or due)
            chunk, n, done = mic.take(k)
            if done is not None:
                clock.completed(k, done)
            filled.append(n)
            k += 1
            continue
        pending.pop(0)  # a frame arrives (as on_audio)
        clock.frame(t_arrive, (j + 1) * B, late=j < mic.next)
        mic.add(j * B, np.ones(B, np.float32), t_arrive)
    return filled, mic.counts


def test_a_lasting_rise_in_latency_costs_one_block_not_the_visit():
    # on time, then 0.8 s later for good (over the 0.3 s grace): one block is filled, then the
    # clock follows the frames and every block is whole again
    filled, counts = _paced(lambda k: 0.05 if k < 4 else 0.85)
    assert filled == [0, 0, 0, 0, 100] + [0] * 7, filled
    assert counts.late == 100 and counts.filled_blocks == 1
    # jitter within the grace: nothing lost
    filled, counts = _paced(lambda k: 0.05 + 0.2 * (k % 2))
    assert filled == [0] * 12 and counts.late == 0
    # the anchor follows an earlier arrival at once (a block that came early is played early)
    clock = StreamClock(1.0, sample_rate=100)
    clock.frame(2.5, 100, late=False)
    assert clock.t0 == pytest.approx(1.5)
    clock.completed(1, 2.9)  # block 1 ended at 2.9: anchor 0.9
    assert clock.t0 == pytest.approx(0.9)
    clock.completed(2, 4.9)  # later: a tenth of the way
    assert clock.t0 == pytest.approx(0.9 + 0.1 * (1.9 - 0.9))


def test_typed_speech_is_queued_after_what_is_already_spoken():
    typed = TypedSpeech(block_n=10)
    assert typed.add(np.ones(15, np.float32), "one", now_sample=5) == 5
    assert typed.add(np.ones(5, np.float32), "two", now_sample=0) == 20
    a, started = typed.take(0)
    assert a.sum() == 5 and started == [(0, 2, "one")]
    b, started = typed.take(2)
    assert b.sum() == 5 and started == [(2, 3, "two")]


def test_close_closes_every_slot_busy_ones_too(tmp_path):
    """Shutting the server down frees each visitor's simulator and GL context, also those of
    visitors still connected (closed on their own thread, after the block they may run)."""
    from sa_moe.commands.serve import build_server

    from .conftest import compose_serve

    server = build_server(
        compose_serve(f"out={tmp_path}", "serve.max_sessions=2"), say=lambda m: None
    )
    a, b = server.acquire(), server.acquire()  # two visitors, neither released
    assert a is not None and b is not None and a is not b and server.acquire() is None
    server.close()
    assert a.live.env._closed and b.live.env._closed


def test_a_resent_old_frame_cannot_move_the_stream_into_the_future():
    clock = StreamClock(1.0, sample_rate=100)
    clock.frame(1.0, 100, late=False)  # block 0 at its end: t0 = 0
    clock.completed(0, 1.0)
    # 10 minutes later the page resends sample 0 (all late): at most "block 3 starts now"
    clock.frame(600.0, 100, late=True, next_block=3)
    assert clock.t0 == pytest.approx(597.0) and clock.deadline(3, 0.0) == pytest.approx(601.0)
