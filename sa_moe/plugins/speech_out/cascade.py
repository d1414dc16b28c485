"""The cascade baseline: each block's decoded words spoken by espeak-ng (not end to end).

Registered as speech output ``espeak_cascade``. Per block, the words the text segment said are
rendered with the model's voice (``render.MODEL_VOICE``, the voice the embedded default's units
are fitted on, so reports compare like with like), their leading and trailing silence trimmed to
``margin_ms``, and queued as audio; each block speaks at most its budget (``units_per_block``
units of ``samples_per_unit`` samples: 1 s per 1 s block), the rest is the backlog. No hidden
state is used: this is what a text-to-speech cascade after the model would say.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .base import SpeechOutput


@dataclass
class _CascadeItem:
    queue: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))


class EspeakCascade(SpeechOutput):
    """Words -> espeak-ng audio per block, with the shared budget and backlog (16 kHz).

    speaker: ``Speaker`` fields (default ``MODEL_VOICE``); margin_ms: silence kept around each
    block's words; threshold: amplitude below which a render's edge counts as silence.
    """

    name = "espeak_cascade"

    def __init__(
        self,
        *,
        speaker: dict[str, Any] | None = None,
        block_seconds: float = 1.0,
        margin_ms: float = 40.0,
        threshold: float = 1e-3,
        cache: bool = True,
    ) -> None:
        super().__init__(sample_rate=16_000, unit_rate=25.0, block_seconds=block_seconds)
        from sa_moe.plugins.speech.tts import EspeakSynthesizer, Speaker

        from .render import MODEL_VOICE

        self.speaker = Speaker(**speaker) if speaker else MODEL_VOICE
        self.speaker.validate()
        self.voice = EspeakSynthesizer(sample_rate=self.sample_rate, cache=cache)
        self.margin = int(round(margin_ms * self.sample_rate / 1000))
        self.threshold = float(threshold)

    def config(self) -> dict[str, Any]:
        """The parameters (for records)."""
        return {"speaker": asdict(self.speaker), "margin": self.margin}

    def _new_item(self, item: int) -> _CascadeItem:
        return _CascadeItem()

    def _trim(self, wave: np.ndarray) -> np.ndarray:
        loud = np.flatnonzero(np.abs(wave) > self.threshold)
        if not len(loud):
            return wave[:0]
        return wave[max(0, loud[0] - self.margin) : loud[-1] + 1 + self.margin]

    def _enqueue(self, state: _CascadeItem, hidden: Any, text_ids: Any, words: str | None) -> int:
        if not words or not words.strip():
            return 0
        wave = self._trim(np.asarray(self.voice.synthesize(words, self.speaker), np.float32))
        state.queue = np.concatenate([state.queue, wave])
        return -(-len(wave) // self.samples_per_unit)

    def _pending(self, state: _CascadeItem) -> int:
        return -(-len(state.queue) // self.samples_per_unit)

    def _speak(self, state: _CascadeItem, n: int) -> np.ndarray:
        k = n * self.samples_per_unit
        out, state.queue = state.queue[:k], state.queue[k:]
        return np.pad(out, (0, k - len(out)))  # whole units: the last one padded with silence
