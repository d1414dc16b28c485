"""One built demo server for the serve tests: tiny ELLSA on the tabletop, one visitor at a time
(so the busy path is reachable). The untrained model with the espeak cascade voice says words in
every block (the shipped checkpoint mostly listens), so every test hears a voice come back; small
cameras and action budgets keep a block near 0.15 s on two loaded cores."""

import json

import numpy as np
import pytest

pytest.importorskip("starlette", reason="sa-moe serve needs starlette: pip install 'sa-moe[serve]'")

ORIGIN = "http://127.0.0.1:8765"
BASE = "http://127.0.0.1:8765"


def compose_serve(*extra):
    from sa_moe.conf import compose

    return compose(
        ["experiment=ellsa", "size=tiny", "env=tabletop", "checkpoint=none",
         "speech_output=espeak_cascade", "run.max_action_tokens=8", "run.image_size=32",
         "serve.max_sessions=1", "serve.grace_s=2", "run.threads=1", *extra]
    )  # fmt: skip


@pytest.fixture(scope="session")
def demo(tmp_path_factory):
    from sa_moe.commands.serve import build_server

    out = tmp_path_factory.mktemp("serve")
    cfg = compose_serve(f"out={out}")
    server = build_server(cfg, say=lambda m: None)
    yield server
    server.close()


@pytest.fixture(scope="session")
def client(demo):
    from starlette.testclient import TestClient

    from sa_moe.serve.app import create_app

    with TestClient(create_app(demo), base_url=BASE) as c:
        yield c


@pytest.fixture(scope="session")
def speech(demo):
    """The user's voice saying the configured task's instruction (16 kHz float32)."""
    from sa_moe.plugins.speech.tts import EspeakSynthesizer

    return EspeakSynthesizer().synthesize(demo.menu[0].instruction, seed=0)


def blocks_of(wave, n, block_n=16000):
    out = np.zeros(n * block_n, np.float32)
    out[: min(len(wave), len(out))] = wave[: len(out)]
    return [out[i * block_n : (i + 1) * block_n] for i in range(n)]


def receive_until(ws, pred, limit=200):
    """Messages (JSON as dicts, binary as bytes) until ``pred(msg)``; returns them all."""
    got = []
    for _ in range(limit):
        m = ws.receive()
        if m.get("type") == "websocket.close":
            got.append({"type": "<closed>", "code": m.get("code"), "reason": m.get("reason")})
            return got
        msg = json.loads(m["text"]) if m.get("text") is not None else m.get("bytes")
        got.append(msg)
        if pred(msg):
            return got
    raise AssertionError(f"no expected message in {limit}: {got[-5:]}")


def connect(client, *, origin=ORIGIN, host="127.0.0.1:8765", path="/ws"):
    """A WebSocket to the app as the page at ``origin`` would open it."""
    headers = {"host": host}
    if origin is not None:
        headers["origin"] = origin
    return client.websocket_connect(path, headers=headers)


def bye(ws):
    """Stop the session and wait for the server to close it (the app has then ended)."""
    ws.send_text(json.dumps({"type": "stop"}))
    return receive_until(ws, lambda m: isinstance(m, dict) and m.get("type") == "<closed>", 400)
