"""The ASGI app: one page, its static files, and one WebSocket per visitor (``protocol.py``).

``create_app(server)`` is a Starlette app. Per visitor (``Visitor``): a receiver reads and checks
the browser's messages, a pacer plays one block per block length of wall-clock time through the
visitor's ``LiveEpisode`` (the model and the simulator run in a worker thread), and a sender
writes what goes out in order. Safety (``settings.py``): loopback by default; a token when one is
set (always on a non-local bind); the ``Host`` of a loopback server must be a loopback name (no
DNS rebinding); a WebSocket's ``Origin`` must be the page's own or one of ``serve.origins``;
message sizes and rates are bounded; a message that breaks the protocol closes that connection
only. Nothing from the browser reaches a path, a config or code: tasks are indices into the
server's menu, seeds bounded integers, typed words go to espeak as plain text, saves go where
the server chooses.
"""

from __future__ import annotations

import asyncio
import contextlib
import html
import json
import math
import secrets
import time
from importlib import resources
from typing import Any
from urllib.parse import urlsplit

import numpy as np
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from sa_moe.runtime.loop import Utterance

from . import protocol as P
from .episode import UNTRANSCRIBED, LiveEpisode
from .pacing import MicInput, StreamClock, TypedSpeech, Utterances
from .server import DemoServer, Slot

HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' blob: data:; "
    "media-src 'self' blob:; connect-src 'self'; style-src 'self'; script-src 'self'; "
    "frame-ancestors 'none'",
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}
MAX_SEED = 49  # the tabletop's fixed initial states (LIBERO's 50)
FIRST_AUDIO_WAIT_S = 3.0  # a mic stream that sends nothing for so long is paced from `start`
#: typed speech queued ahead of the stream at most [blocks] (each message is synthesized once)
MAX_TYPED_BLOCKS = 30


def _static_dir() -> str:
    return str(resources.files("sa_moe.serve") / "static")


def _page(title: str, body: str, status: int) -> HTMLResponse:
    """A notice page; ``title`` and ``body`` are text (escaped: a request's Host may be in it)."""
    title, body = html.escape(title), html.escape(body)
    doc = (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{title}</title>"
        f"<link rel='stylesheet' href='/static/style.css'></head><body class='notice'>"
        f"<h1>{title}</h1><p id='notice'>{body}</p></body></html>"
    )
    return HTMLResponse(doc, status_code=status, headers=HEADERS)


def _loopback_host(host_header: str) -> bool:
    from .settings import is_loopback

    host = urlsplit(f"//{host_header}").hostname or ""
    return is_loopback(host)


class Gate:
    """The checks every request passes: Host, token and (WebSockets) Origin."""

    def __init__(self, server: DemoServer) -> None:
        self.s = server.settings

    def token_ok(self, given: str | None) -> bool:
        if self.s.token is None:
            return True
        return given is not None and secrets.compare_digest(given.encode(), self.s.token.encode())

    def host_ok(self, host_header: str) -> bool:
        return not self.s.local or _loopback_host(host_header)

    def origin_ok(self, origin: str | None, host_header: str) -> bool:
        if origin is None:  # not a browser (a browser always sends one on a WebSocket)
            return True
        origin = origin.rstrip("/")
        if origin in self.s.origins:
            return True
        parts = urlsplit(origin)
        return parts.scheme in ("http", "https") and parts.netloc == host_header


def create_app(server: DemoServer) -> Starlette:
    """The Starlette app serving ``server`` (see the module docstring)."""
    gate = Gate(server)
    index = (resources.files("sa_moe.serve") / "static" / "index.html").read_text()

    async def page(request: Request) -> Response:
        host = request.headers.get("host", "")
        if not gate.host_ok(host):
            return _page("refused", f"host {host!r} is not this loopback server", 400)
        if not gate.token_ok(request.query_params.get("token")):
            return _page(
                "access token needed",
                "this server needs its access token: open the URL it printed (…/?token=…)",
                401,
            )
        if server.in_use >= server.settings.max_sessions:
            return _page(
                "busy",
                f"sa-moe serve is busy: {server.settings.max_sessions} visitor(s) already talk "
                "to the model, as many as this machine serves in real time. Try again later.",
                503,
            )
        return HTMLResponse(index, headers=HEADERS)

    async def ws_endpoint(ws: WebSocket) -> None:
        host = ws.headers.get("host", "")
        refused = None
        if not gate.host_ok(host):
            refused = f"host {host!r} is not this loopback server"
        elif not gate.origin_ok(ws.headers.get("origin"), host):
            refused = f"origin {ws.headers.get('origin')!r} is not this page's"
        elif not gate.token_ok(ws.query_params.get("token")):
            refused = "access token missing or wrong"
        if refused is not None:
            await ws.close(code=P.CLOSE_POLICY, reason=refused[:120])
            return
        await ws.accept()
        slot = await asyncio.to_thread(server.acquire)
        if slot is None:
            await ws.send_text(json.dumps({
                "type": "busy", "capacity": server.settings.max_sessions,
                "message": f"sa-moe serve is busy: {server.settings.max_sessions} visitor(s) "
                "already talk to the model, as many as this machine serves in real time. "
                "Try again later."}))  # fmt: skip
            await ws.close(code=P.CLOSE_BUSY, reason="busy")
            return
        try:
            await Visitor(server, slot, ws, slot.visitor).run()
        finally:
            server.release(slot)

    routes = [
        Route("/", page),
        WebSocketRoute("/ws", ws_endpoint),
        Mount("/static", StaticFiles(directory=_static_dir()), name="static"),
    ]
    app = Starlette(routes=routes)  # the caller owns (and closes) the server
    app.state.server = server
    return app


class Visitor:
    """One connection: receiver, pacer and sender (see the module docstring)."""

    def __init__(self, server: DemoServer, slot: Slot, ws: WebSocket, number: int) -> None:
        self.server, self.slot, self.ws, self.number = server, slot, ws, number
        s = server.settings
        self.live: LiveEpisode = slot.live
        self.block_s, self.block_n = self.live.block_s, self.live.block_n
        self.max_samples = int(s.max_audio_seconds * P.SAMPLE_RATE)
        self.limit = P.RateLimit(s.max_messages_per_second, 2 * s.max_messages_per_second)
        self.out: asyncio.Queue = asyncio.Queue(maxsize=256)
        self.wake = asyncio.Event()
        self.started = False
        self.mic = False
        self.requests: list[dict[str, Any]] = []  # reset / save, done between blocks
        self.saves = 0
        self.answer_ms: list[float] = []
        self.closing: tuple[int, str] | None = None
        self.side_tasks: set[asyncio.Future] = set()  # ASR transcriptions under way

    # ---- the three tasks ---------------------------------------------------------------------
    async def run(self) -> None:
        await self.send_json(self.ready())
        tasks = [asyncio.create_task(c) for c in (self.receive(), self.pace(), self.send())]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                exc = t.exception()
                if exc is not None and not isinstance(exc, WebSocketDisconnect):
                    raise exc
        finally:
            for t in [*tasks, *self.side_tasks]:
                t.cancel()
            await asyncio.gather(*tasks, *self.side_tasks, return_exceptions=True)
            if self.closing is not None:
                with contextlib.suppress(Exception):
                    await self.ws.close(code=self.closing[0], reason=self.closing[1][:120])

    def ready(self) -> dict[str, Any]:
        srv = self.server
        return {
            "type": "ready",
            "experiment": srv.cfg.get("name"),
            "checkpoint": srv.checkpoint,
            "block_seconds": self.block_s,
            "sample_rate": P.SAMPLE_RATE,
            "speech_rate": self.live.speech_rate,
            "voice": self.live.session.speech_output is not None,
            "tasks": [c.to_json() for c in srv.menu],
            "max_seed": MAX_SEED,
            "asr": srv.asr_judge.info.label if srv.asr_judge is not None else None,
            "capacity": srv.settings.max_sessions,
            "max_audio_samples": self.max_samples,
            "max_typed_chars": P.MAX_TYPED_CHARS,
            "save": srv.settings.max_saves > 0,
            "threads": srv.threads,
        }

    async def receive(self) -> None:
        """Read, check and dispatch the browser's messages; a bad one closes this connection."""
        while True:
            msg = await self.ws.receive()
            if msg["type"] == "websocket.disconnect":
                raise WebSocketDisconnect(msg.get("code", 1000))
            try:
                now = time.perf_counter()
                if not self.limit.allow(now):
                    raise P.ProtocolError(
                        f"more than {self.server.settings.max_messages_per_second:g} messages "
                        "per second",
                        P.CLOSE_POLICY,
                    )
                if msg.get("bytes") is not None:
                    self.on_audio(P.parse_audio(msg["bytes"], self.max_samples), now)
                elif msg.get("text") is not None:
                    n = len(self.server.menu)
                    await self.on_control(P.parse_control(msg["text"], n, MAX_SEED))
            except P.ProtocolError as exc:
                await self.send_json({"type": "error", "message": str(exc), "fatal": True})
                self.closing = (exc.code, str(exc))
                await self.out.join()  # the error reaches the page before the close
                return

    def on_audio(self, frame: P.AudioFrame, now: float) -> None:
        if not (self.started and self.mic):
            raise P.ProtocolError("audio before a {'type': 'start', 'mic': true} message")
        if self.mic_offset is None:
            # the page counts samples from its first; a mic that opened after blocks were played
            # (FIRST_AUDIO_WAIT_S) starts at the next unplayed block, else all of it is late
            self.mic_offset = self.mic_in.next * self.block_n - frame.start
        start, end = (
            frame.start + self.mic_offset,
            frame.start + self.mic_offset + len(frame.samples),
        )
        # frames far ahead (a pacer held up by a save or a reset) are dropped and counted by
        # MicInput, not fatal; a pacer that far behind skips to the present
        nxt = self.mic_in.next
        self.clock.frame(now, end, late=(end - 1) // self.block_n < nxt, next_block=nxt)
        self.mic_in.add(start, frame.samples, now)
        self.wake.set()

    async def on_control(self, msg: dict[str, Any]) -> None:
        kind = msg["type"]
        if kind == "start":
            if self.started:
                raise P.ProtocolError("a second 'start' on one connection; send 'reset'")
            self.started, self.mic = True, msg["mic"]
            self.mic_in = MicInput(self.block_n)
            self.mic_offset: int | None = None  # stream sample of the page's sample 0
            self.typed = TypedSpeech(self.block_n)
            self.utterances = Utterances(self.live.session.speech_threshold)
            self.clock = StreamClock(self.block_s, P.SAMPLE_RATE)  # mic: anchored by a frame
            self.t_start = time.perf_counter()
            self.stream_block = 0  # blocks of wall-clock stream played (over resets)
            self.spans: list[tuple[int, int, str]] = []  # typed words: (first, end) episode blocks
            await self.reset_episode(msg["task"], msg["seed"])
            if not self.mic:  # the clock starts once the episode is there (a build is not lag)
                self.clock.t0 = time.perf_counter()
            self.wake.set()
        elif not self.started:
            raise P.ProtocolError(f"{kind!r} before 'start'")
        elif kind == "text":
            if self.live.ended:
                await self.send_json({"type": "error", "message": "the episode ended: reset",
                                      "fatal": False})  # fmt: skip
                return
            queued = self.typed.end - self.stream_block * self.block_n if self.typed.end else 0
            if queued > MAX_TYPED_BLOCKS * self.block_n:  # one visitor cannot queue minutes
                await self.send_json({"type": "error", "fatal": False, "message":
                                      f"typed speech is {queued / self.block_n:.0f} blocks ahead; "
                                      "wait until it has been spoken"})  # fmt: skip
                return
            voice = self.slot.system.voice
            wave = await asyncio.to_thread(voice.synthesize, msg["text"], seed=self.live.seed)
            self.typed.add(wave, msg["text"], self.stream_block * self.block_n)
        elif kind in ("reset", "save"):
            self.requests.append(msg)
            self.wake.set()
        elif kind == "stop":
            self.closing = (1000, "stop")
            raise WebSocketDisconnect(1000)

    async def reset_episode(self, task: int, seed: int) -> None:
        choice = self.server.menu[task]
        env = None
        if choice != self.slot.choice:
            env = await self.on_slot(self.server.new_env, choice, self.slot.system)
            self.slot.choice = choice
        cams = await self.on_slot(self.live.reset, seed, env)
        self.spans = []
        self.utterances = Utterances(self.live.session.speech_threshold)
        await self.send_json({"type": "episode", "task": task, "name": self.live.rec.task,
                              "instruction": self.live.rec.instruction, "seed": seed})  # fmt: skip
        await self.send_cameras(-1, cams)

    async def pace(self) -> None:
        """One block per block length of wall-clock time (see ``pacing.py``)."""
        s = self.server.settings
        while not self.started:
            await self._wait(None)
        while True:
            held_by = ""  # a reset or save that held the pacer up: its time is not lag
            while self.requests:
                req = self.requests.pop(0)
                held_by = req["type"]
                if req["type"] == "reset":
                    await self.reset_episode(req["task"], req["seed"])
                else:
                    await self.save()
                if not self.mic:  # re-anchor: the reset's build or the save is not lag
                    self.clock.t0 = time.perf_counter() - self.stream_block * self.block_s
            K = self.stream_block
            if self.mic and self.clock.t0 is None:  # no mic audio yet
                if time.perf_counter() - self.t_start < FIRST_AUDIO_WAIT_S:
                    await self._wait(0.1)
                    continue
                # pace silence from now on (from t_start, block 0 would be 3 s late: "behind")
                self.clock.t0 = time.perf_counter() - K * self.block_s
            grace = s.grace_s if self.mic else 0.0
            while not (self.mic and self.mic_in.ready(K)) and not self.requests:
                left = self.clock.deadline(K, grace) - time.perf_counter()  # a frame may move it
                if left <= 0:
                    break
                await self._wait(left)
            if self.requests:
                continue
            deadline = self.clock.deadline(K, grace)
            lag = time.perf_counter() - deadline
            if lag > s.max_lag_s:  # behind the wall clock: skip to now and say so
                n = max(1, math.ceil(lag / self.block_s))  # never 0: the loop must move on
                if self.mic:
                    for j in range(n):
                        self.mic_in.skip(K + j)
                self.stream_block += n
                why = (f"the {held_by} took {lag:.1f} s" if held_by
                       else f"the server cannot keep up: {lag:.1f} s behind")  # fmt: skip
                await self.send_json({"type": "status", "behind": not held_by,
                                      "lag_s": round(lag, 2), "skipped": n,
                                      "message": f"{why}; skipped {n} block(s) of audio"})  # fmt: skip
                continue
            if self.mic:
                chunk, filled, done = self.mic_in.take(K)
                if done is not None:  # follow the arrivals (clock drift)
                    self.clock.completed(K, done)
            else:
                chunk, filled, done = np.zeros(self.block_n, np.float32), 0, deadline
            self.stream_block += 1
            if self.live.ended:
                continue
            await self.play_block(chunk, filled, done, lag)

    async def play_block(
        self, mic: np.ndarray, filled: int, done: float | None, lag: float
    ) -> None:
        live, k = self.live, self.live.block
        typed, started = self.typed.take(self.stream_block - 1)
        chunk = mic if typed is None else np.clip(mic + typed, -1.0, 1.0)
        for first, end, text in started:
            span = (k, k + (end - first), text)
            self.spans.append(span)
            live.rec.script.append(Utterance(k * self.block_s, text, "typed"))
        heard = [t for a, b, t in self.spans if a <= k < b]
        voiced = self.mic and float(np.abs(mic).max()) > live.session.speech_threshold
        if voiced:
            heard.append(UNTRANSCRIBED)
        problems = []
        if filled:
            problems.append(f"{filled} mic samples missing at the deadline: played as silence")
        model = await self.on_slot(live.model_step, chunk)
        item, out = model.item, model.out
        counts = self.mic_in.counts.to_json() if self.mic else {}
        msg = {
            "type": "block", "block": k, "t": k * self.block_s, "heard": heard,
            "said": item.text, "silence": item.silence, "acting": item.acting,
            "cancelled": item.cancelled, "problems": item.problems + problems,
            "latency_ms": {n: round(v * 1e3, 2) for n, v in out.timings.items()},
            "speech_ms": round(model.speech_ms, 2),
            "model_ms": round(model.seconds * 1e3, 2), "block_ms": self.block_s * 1e3,
            "rtf": round(out.realtime_factor, 4), "filled": filled, "audio_in": counts,
            "lag_ms": round(max(0.0, lag) * 1e3, 1),
        }  # fmt: skip
        await self.out.put(("answer", msg, done))
        if model.wave is not None:
            await self.out.put(("bytes", P.binary(P.KIND_AUDIO, k, P.pcm16(model.wave)), None))
        env = await self.on_slot(live.env_step, item)
        rec = live.finish_block(model, env, heard, problems)
        await self.send_cameras(k, env.cameras)  # then `env`: the last message of a block
        await self.send_json({
            "type": "env", "block": k, "env_steps": env.steps, "success": env.success,
            "env_ms": round(env.seconds * 1e3, 2),
            "compute_ms": round((model.seconds + env.seconds) * 1e3, 2),
            "rtf_total": round((model.seconds + env.seconds) / self.block_s, 4),
            "problems": rec.problems})  # fmt: skip
        if self.mic:
            utt = self.utterances.add(k, mic)
            if utt is not None:
                self.transcribe(*utt)
        if live.ended:
            await self.send_json({"type": "ended", "ended_by": live.ended_by,
                                  "success": live.rec.success})  # fmt: skip

    def transcribe(self, first: int, end: int, audio: np.ndarray) -> None:
        """The ASR's words for an utterance, in the record and on the page, when ready."""
        judge = self.server.asr_judge
        if judge is None:
            return
        loop = asyncio.get_running_loop()
        live, episode = self.live, self.live.rec

        async def later() -> None:
            text = await loop.run_in_executor(self.server.side, judge.transcribe, audio)
            if live.rec is not episode:  # the episode was reset meanwhile
                return
            text = text.strip() or UNTRANSCRIBED
            live.set_heard(range(first, end), text, first * self.block_s, "spoken")
            await self.send_json({"type": "heard", "first": first, "end": end, "text": text})

        task = asyncio.ensure_future(later())
        self.side_tasks.add(task)  # cancelled when the visit ends (Visitor.run)
        task.add_done_callback(self.side_tasks.discard)

    async def save(self) -> None:
        s = self.server.settings
        if self.saves >= s.max_saves or not self.live.rec.blocks:
            why = (
                "nothing to save yet"
                if not self.live.rec.blocks
                else (f"at most {s.max_saves} saves per visitor")
            )
            await self.send_json({"type": "error", "message": f"not saved: {why}",
                                  "fatal": False})  # fmt: skip
            return
        from sa_moe.runtime.loop import write_outputs

        self.saves += 1
        extra = {}
        if self.answer_ms:
            a = np.asarray(self.answer_ms)
            extra = {"answer_ms_p50": float(np.percentile(a, 50)),
                     "answer_ms_p90": float(np.percentile(a, 90))}  # fmt: skip
        if self.mic:
            extra["audio_in"] = self.mic_in.counts.to_json()
        rec, frames = self.live.record(extra)
        out = self.server.episode_dir(self.number, self.saves)
        loop = asyncio.get_running_loop()
        paths = await loop.run_in_executor(self.server.side, write_outputs, rec, frames, out)
        self.server.say(f"saved: {out}")
        await self.send_json({"type": "saved", "name": out.name, "blocks": len(rec.blocks),
                              "files": sorted(p.name for p in paths.values())})  # fmt: skip

    # ---- sending -----------------------------------------------------------------------------
    async def send_json(self, msg: dict[str, Any]) -> None:
        await self.out.put(("json", msg, None))

    async def send_cameras(self, k: int, cams: dict[str, np.ndarray]) -> None:
        kinds = {"front": P.KIND_FRONT, "wrist": P.KIND_WRIST}
        frames = [(kinds[r], img) for r, img in cams.items() if r in kinds]
        if not frames:
            return
        block = k if k >= 0 else P.NO_BLOCK
        data = await asyncio.to_thread(
            lambda: [P.binary(c, block, P.jpeg(img)) for c, img in frames]
        )
        for d in data:
            if self.out.qsize() < self.out.maxsize // 2:  # a slow page misses frames, not words
                await self.out.put(("bytes", d, None))

    async def send(self) -> None:
        while True:
            kind, payload, done = await self.out.get()
            try:
                if kind == "bytes":
                    await self.ws.send_bytes(payload)
                else:
                    if kind == "answer" and done is not None:
                        ms = (time.perf_counter() - done) * 1e3
                        payload["answer_ms"] = round(ms, 2)
                        self.answer_ms.append(ms)
                    await self.ws.send_text(json.dumps(payload))
            finally:
                self.out.task_done()

    async def on_slot(self, fn: Any, *args: Any) -> Any:
        """``fn(*args)`` on the slot's own thread (the model's and the simulator's)."""
        return await asyncio.get_running_loop().run_in_executor(self.slot.thread, fn, *args)

    async def _wait(self, timeout: float | None) -> None:
        self.wake.clear()
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(self.wake.wait(), timeout)
