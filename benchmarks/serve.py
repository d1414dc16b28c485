"""sa-moe serve end to end: answer latency and how many real-time visitors these cores hold.

A real server (``sa_moe.serve``: uvicorn, the WebSocket protocol, one slot per visitor) runs the
configured experiment (default: tiny ELLSA with the shipped checkpoint on the tabletop, 64 px
cameras, the trained voice). N simulated visitors connect at once; each speaks the task's
instruction (espeak) block by block in real time, as the page does (a block of mic samples sent
when its last sample is captured), and then listens. Measured per block, on the server:

- ``answer_ms``: from the arrival of the block's last audio sample to the first byte of that
  block's answer (the ``block`` message: words, acting state) leaving the socket;
- ``rtf``: the session's compute for the block (the model with its voice, as ``sa-moe run``
  reports the real-time factor) / block length; ``total_rtf`` adds the simulator's steps and
  rendering, which the server also does per block.

N goes 1, 2, ... until a visitor's p90 RTF passes 0.25; the last line is the number that held.

    python benchmarks/serve.py [--blocks 15] [--max-sessions 4] [--threads 1|2|both] [overrides...]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import threading
import time

import numpy as np

RTF_LIMIT = 0.25


def start_server(overrides: list[str], sessions: int):
    import uvicorn

    from sa_moe.commands.serve import build_server
    from sa_moe.conf import compose
    from sa_moe.serve.app import create_app

    cfg = compose(["experiment=ellsa", "size=tiny", "env=tabletop", *overrides,
                   f"serve.max_sessions={sessions}", "out=/tmp/sa-moe-serve-bench"])  # fmt: skip
    demo = build_server(cfg, say=lambda m: None)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(demo), host="127.0.0.1", port=port,
                                           log_level="warning"))  # fmt: skip
    threading.Thread(target=server.run, daemon=True).start()
    while not server.started:
        time.sleep(0.05)
    return demo, server, port


async def visitor(port: int, speech: np.ndarray, blocks: int, task: int) -> dict[str, list]:
    from websockets.asyncio.client import connect

    from sa_moe.serve.protocol import encode_audio

    url, origin = f"ws://127.0.0.1:{port}/ws", f"http://127.0.0.1:{port}"
    n = 16000
    audio = np.zeros(blocks * n, np.float32)
    audio[: min(len(speech), len(audio))] = speech[: len(audio)]
    got: dict[str, list] = {"answer_ms": [], "rtf": [], "model_rtf": []}
    async with connect(url, origin=origin, max_size=2**22) as ws:
        ready = json.loads(await ws.recv())
        assert ready["type"] == "ready", ready
        await ws.send(json.dumps({"type": "start", "mic": True, "task": task, "seed": 0}))
        t0 = time.perf_counter()

        async def speak() -> None:
            for k in range(blocks):
                await asyncio.sleep(max(0.0, t0 + (k + 1) - time.perf_counter()))
                await ws.send(encode_audio(k * n, audio[k * n : (k + 1) * n]))

        sender = asyncio.create_task(speak())
        envs = 0
        while envs < blocks:
            m = await ws.recv()
            if isinstance(m, bytes):
                continue
            msg = json.loads(m)
            if msg["type"] == "block" and msg.get("answer_ms") is not None:
                got["answer_ms"].append(msg["answer_ms"])
                got["model_rtf"].append(msg["rtf"])
            elif msg["type"] == "env":
                envs += 1
                got["rtf"].append(msg["rtf_total"])
            elif msg["type"] in ("busy", "error", "ended"):
                raise RuntimeError(msg)
        await sender
        await ws.send(json.dumps({"type": "stop"}))
    return got


def run_level(port: int, speech: np.ndarray, sessions: int, blocks: int, menu: int):
    async def all_of() -> list[dict[str, list]]:
        return await asyncio.gather(*(visitor(port, speech, blocks, i % menu)
                                      for i in range(sessions)))  # fmt: skip

    return asyncio.run(all_of())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--blocks", type=int, default=15)
    ap.add_argument("--max-sessions", type=int, default=4)
    ap.add_argument("--threads", default="1", help="torch threads: 1, 2 or both")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    from sa_moe.plugins.speech.tts import EspeakSynthesizer

    holds = {}
    for threads in ["1", "2"] if args.threads == "both" else [args.threads]:
        demo, server, port = start_server([*args.overrides, f"run.threads={threads}"],
                                          args.max_sessions)  # fmt: skip
        speech = EspeakSynthesizer().synthesize(demo.menu[0].instruction, seed=0)
        print(f"threads: {threads}")
        print(f"checkpoint: {demo.checkpoint}")
        held = 0
        for n in range(1, args.max_sessions + 1):
            results = run_level(port, speech, n, args.blocks, len(demo.menu))
            warm = [{k: v[1:] for k, v in r.items()} for r in results]  # block 0 warms up
            ans = np.concatenate([r["answer_ms"] for r in warm])
            total = [float(np.percentile(r["rtf"], 90)) for r in warm]
            p90s = [float(np.percentile(r["model_rtf"], 90)) for r in warm]
            print(f"sessions_{n}_answer_ms_p50: {np.percentile(ans, 50):.1f}")
            print(f"sessions_{n}_answer_ms_p90: {np.percentile(ans, 90):.1f}")
            print(f"sessions_{n}_rtf_p90_worst: {max(p90s):.3f}")
            print(f"sessions_{n}_total_rtf_p90_worst: {max(total):.3f}")
            if max(p90s) > RTF_LIMIT:
                break
            held = n
        holds[threads] = held
        print(f"threads_{threads}_realtime_sessions: {held}")
        server.should_exit = True
        time.sleep(1.0)
        demo.close()
    if len(holds) == 2:
        print(f"sessions_1_thread_over_2_threads: {holds['1']}/{holds['2']}")
    print(f"realtime_sessions: {max(holds.values())}")


if __name__ == "__main__":
    main()
