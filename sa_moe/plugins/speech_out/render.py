"""espeak-ng renders of the model's answers with word timings: the targets of the speech output.

``render(text)`` speaks ``text`` with the model's voice (one fixed espeak ``Speaker``) and returns
the 16 kHz waveform with the sample where each word starts (espeak's word events).
``chunk_spans(render, text, ends)`` cuts the waveform at text chunk ends (character offsets of
the 8-id chunks the text segment says per block): a word belongs to the chunk that holds its
*last* character, so a chunk's speech never needs text that arrives later; chunk ``c`` spans from
the start of its first word to the start of the next chunk's first word (the first chunk from 0,
the last to the end). A chunk that completes no word gets no speech.

The binding is ``sa_moe.plugins.speech.tts.EspeakLibrary`` with its audio callback extended to read
the event list (``espeak_EVENT``, speak_lib.h), in a private copy of libespeak-ng of its own.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sa_moe.plugins.speech.audio import SAMPLE_RATE, resample
from sa_moe.plugins.speech.tts import EspeakError, EspeakLibrary, Speaker

_EVENT_END_OF_LIST = 0
_EVENT_WORD = 1


class _Event(ctypes.Structure):
    """``espeak_EVENT`` of speak_lib.h."""

    _fields_ = [
        ("type", ctypes.c_int),
        ("unique_identifier", ctypes.c_uint),
        ("text_position", ctypes.c_int),  # 1-based character offset
        ("length", ctypes.c_int),  # characters
        ("audio_position", ctypes.c_int),  # ms
        ("sample", ctypes.c_int),  # at the native rate
        ("user_data", ctypes.c_void_p),
        ("id", ctypes.c_char * 8),
    ]


class _EventLibrary(EspeakLibrary):
    """``EspeakLibrary`` that also records word events (``words``: (char start, length, sample))."""

    def __init__(self) -> None:
        self.words: list[tuple[int, int, int]] = []
        super().__init__()

    def _on_audio(self, wav: ctypes._Pointer, n: int, events: int) -> int:
        if n > 0 and wav:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
        if events:
            ev = ctypes.cast(events, ctypes.POINTER(_Event))
            i = 0
            while ev[i].type != _EVENT_END_OF_LIST:
                if ev[i].type == _EVENT_WORD:
                    e = ev[i]
                    self.words.append((e.text_position - 1, e.length, e.sample))
                i += 1
        return 0


_LIB: _EventLibrary | None = None
_LIB_LOCK = threading.Lock()


def _library() -> _EventLibrary:
    global _LIB
    with _LIB_LOCK:
        if _LIB is None:
            import atexit

            _LIB = _EventLibrary()
            atexit.register(_LIB.close)
        return _LIB


#: the model's own voice (one speaker: the units are fitted on it)
MODEL_VOICE = Speaker(voice="en-us", variant=None, rate=175, pitch=50, pitch_range=50)


@dataclass(frozen=True)
class Render:
    """One answer spoken: ``wave`` float32 ``[samples]`` at ``sample_rate``; ``words``: per word
    (first character, length in characters, first sample)."""

    text: str
    wave: np.ndarray
    words: tuple[tuple[int, int, int], ...]
    sample_rate: int = SAMPLE_RATE


def render(text: str, speaker: Speaker = MODEL_VOICE, sample_rate: int = SAMPLE_RATE) -> Render:
    """Speak ``text`` with espeak-ng; returns the ``Render`` (deterministic: fresh library image)."""
    if not isinstance(text, str) or not text.strip():
        raise EspeakError(f"text to speak must be a non-empty string, got {text!r}")
    lib = _library()
    with _LIB_LOCK:  # the word list is per render
        lib.words = []
        pcm, rate = lib.synthesize(text, speaker)
        words = list(lib.words)
    if pcm.size == 0:
        raise EspeakError(f"espeak-ng produced no audio for {text[:60]!r}")
    wave = np.clip(resample(pcm.astype(np.float32) / 32768.0, rate, sample_rate), -1.0, 1.0)
    scale = sample_rate / rate
    return Render(
        text,
        wave.astype(np.float32),
        tuple((c, n, int(round(s * scale))) for c, n, s in words),
        sample_rate,
    )


def chunk_spans(r: Render, ends: Sequence[int]) -> list[tuple[int, int]]:
    """Sample spans ``[start, stop)`` of each text chunk (see the module docstring).

    ends: the character offset in ``r.text`` where each chunk ends (non-decreasing; the last one
    is ``len(text)``, or any larger number)."""
    n = len(r.wave)
    first: list[int | None] = [None] * len(ends)
    for char, length, sample in r.words:
        last_char = char + max(length, 1)
        c = next((i for i, e in enumerate(ends) if last_char <= e), len(ends) - 1)
        if first[c] is None:
            first[c] = min(max(sample, 0), n)
    cuts = [0] * len(ends)
    nxt = n
    for c in range(len(ends) - 1, -1, -1):  # a chunk ends where the next chunk with words starts
        cuts[c] = nxt
        if first[c] is not None:
            nxt = first[c]
    spans, start = [], 0
    for c in range(len(ends)):
        stop = cuts[c] if first[c] is not None else start
        if c == len(ends) - 1:
            stop = n
        spans.append((start, max(start, stop)))
        start = max(start, stop)
    return spans
