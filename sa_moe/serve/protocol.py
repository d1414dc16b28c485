"""The wire protocol between the page and the server: one WebSocket per visitor.

Browser -> server:

- binary ``audio``: ``uint32 LE start`` (the index of the first sample in the visitor's stream,
  counted from 0 at ``start``) then ``int16 LE`` mono PCM at 16 kHz; at most
  ``max_audio_seconds`` per frame. The page sends one block of samples per frame.
- text (JSON objects, at most ``MAX_TEXT_BYTES``): ``{"type": "start", "mic": bool, "task": i,
  "seed": n}`` (``task`` is an index into the ``ready`` message's task list, never a name that
  reaches a config), ``{"type": "text", "text": "..."}`` (typed words, spoken by espeak into the
  stream), ``{"type": "reset", "task": i, "seed": n}``, ``{"type": "save"}``, ``{"type": "stop"}``.

Server -> browser:

- text (JSON): ``ready`` (the session's facts and the task list), ``episode`` (a new episode
  started), ``block`` (per block: heard, said, acting, per-stage latency, audio-in accounting),
  ``env`` (the simulator's steps and success in the block), ``heard`` (the ASR's words for an
  utterance, after it ended), ``status`` (the server is behind), ``ended``, ``saved``, ``busy``,
  ``error``;
- binary: ``uint8 kind, uint32 LE block`` then the payload: kind 1 the model's voice (``int16 LE``
  PCM at ``ready.speech_rate``), kind 2 the front camera and kind 3 the wrist camera (JPEG).

A message that breaks these rules raises ``ProtocolError``; the server closes that connection
(code 1003 or 1008) and no other.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from sa_moe.errors import SaMoeError

SAMPLE_RATE = 16_000
MAX_TEXT_BYTES = 2048  # one JSON control message
MAX_TYPED_CHARS = 200  # typed words per message
AUDIO_HEADER = struct.Struct("<I")
OUT_HEADER = struct.Struct("<BI")
KIND_AUDIO, KIND_FRONT, KIND_WRIST = 1, 2, 3
NO_BLOCK = 0xFFFFFFFF  # a camera frame of the reset, before block 0
CLIENT_TYPES = ("start", "text", "reset", "save", "stop")
#: WebSocket close codes: unsupported data (malformed), policy (limits, origin, token), busy
CLOSE_MALFORMED, CLOSE_POLICY, CLOSE_BUSY = 1003, 1008, 1013


class ProtocolError(SaMoeError, ValueError):
    """A message from the browser that breaks the protocol (closes that connection only)."""

    def __init__(self, message: str, code: int = CLOSE_MALFORMED) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class AudioFrame:
    """Mic samples ``[n]`` float32 in [-1, 1] starting at stream sample ``start``."""

    start: int
    samples: np.ndarray


def parse_audio(data: bytes, max_samples: int) -> AudioFrame:
    """An ``audio`` frame (``uint32 start`` + int16 PCM), checked."""
    if len(data) < AUDIO_HEADER.size + 2 or (len(data) - AUDIO_HEADER.size) % 2:
        raise ProtocolError(
            f"audio frame of {len(data)} bytes: give a 4-byte sample index and int16 samples"
        )
    n = (len(data) - AUDIO_HEADER.size) // 2
    if n > max_samples:
        raise ProtocolError(
            f"audio frame of {n} samples; at most {max_samples} per frame", CLOSE_POLICY
        )
    (start,) = AUDIO_HEADER.unpack_from(data)
    pcm = np.frombuffer(data, dtype="<i2", offset=AUDIO_HEADER.size)
    return AudioFrame(int(start), pcm.astype(np.float32) / 32768.0)


def encode_audio(start: int, samples: np.ndarray) -> bytes:
    """The browser side of ``parse_audio`` (tests and the benchmark speak through it)."""
    pcm = np.clip(np.asarray(samples, dtype=np.float32), -1.0, 1.0)
    return AUDIO_HEADER.pack(start) + (pcm * 32767.0).astype("<i2").tobytes()


def _int(msg: dict[str, Any], key: str, lo: int, hi: int, default: int) -> int:
    value = msg.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ProtocolError(f"{msg.get('type')}.{key}={value!r}: give an integer in {lo}..{hi}")
    return value


def parse_control(text: str, n_tasks: int, max_seed: int) -> dict[str, Any]:
    """A JSON control message as a checked dict (``type`` and only the fields it may carry)."""
    if len(text.encode("utf-8", "replace")) > MAX_TEXT_BYTES:
        raise ProtocolError(f"control message over {MAX_TEXT_BYTES} bytes", CLOSE_POLICY)
    try:
        msg = json.loads(text)
    except (ValueError, RecursionError):  # RecursionError: nesting deeper than the parser goes
        raise ProtocolError("control message is not JSON (or nested too deeply)") from None
    if not isinstance(msg, dict) or msg.get("type") not in CLIENT_TYPES:
        kind = msg.get("type") if isinstance(msg, dict) else type(msg).__name__
        raise ProtocolError(f"control message type {kind!r}; known: {', '.join(CLIENT_TYPES)}")
    kind = msg["type"]
    if kind in ("start", "reset"):
        out: dict[str, Any] = {
            "type": kind,
            "task": _int(msg, "task", 0, n_tasks - 1, 0),
            "seed": _int(msg, "seed", 0, max_seed, 0),
        }
        if kind == "start":
            mic = msg.get("mic", False)
            if not isinstance(mic, bool):
                raise ProtocolError(f"start.mic={mic!r}: give true or false")
            out["mic"] = mic
        return out
    if kind == "text":
        words = msg.get("text")
        if not isinstance(words, str) or not words.strip():
            raise ProtocolError("text.text: give the words to say as a non-empty string")
        if len(words) > MAX_TYPED_CHARS:
            raise ProtocolError(
                f"text.text of {len(words)} characters; at most {MAX_TYPED_CHARS}", CLOSE_POLICY
            )
        printable = "".join(c for c in words if c.isprintable()).strip()
        if not printable:
            raise ProtocolError("text.text has no printable characters")
        return {"type": "text", "text": printable}
    return {"type": kind}


def binary(kind: int, block: int, payload: bytes) -> bytes:
    """A server -> browser binary frame."""
    return OUT_HEADER.pack(kind, block) + payload


def pcm16(wave: np.ndarray) -> bytes:
    """float32 ``[n]`` -> int16 LE bytes."""
    return (
        (np.clip(np.asarray(wave, dtype=np.float32), -1.0, 1.0) * 32767.0).astype("<i2").tobytes()
    )


def jpeg(image: np.ndarray, quality: int = 85) -> bytes:
    """An ``[H, W, 3]`` uint8 camera frame as JPEG bytes."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


class RateLimit:
    """A token bucket: ``rate`` messages per second, bursts of ``burst``."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst = float(rate), float(burst)
        self.tokens, self.t = float(burst), None

    def allow(self, now: float) -> bool:
        """Whether one more message at ``now`` (seconds) is within the limit."""
        if self.t is not None:
            self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True
