"""The speech-output plugin kind: the model's own voice, streaming, one time block at a time.

A speech output (registered with ``sa_moe_register_speech_outputs``, chosen by the config's
``speech_output:`` node, built into ``System.speech_output``) is a ``SpeechOutput``:

- ``sample_rate`` (Hz) and ``unit_rate`` (speech units per second, 25) are declared;
  ``units_per_block = floor(unit_rate * block_seconds)`` is the budget of one block (25 units for
  a 1 s block, 12 for 0.48 s): a block never speaks more than its own length;
- ``start(batch=1, *, block_seconds=None)`` begins a stream of ``batch`` items (and sets the block
  length); ``reset()`` forgets the stream, keeping batch and block length;
- ``step(hidden [N, d] | None, text_ids=None, *, words=None, item=0) -> float32 [samples]``
  consumes what item ``item``'s text segment said in one block (the speech expert's last-layer
  states at its ``N`` text positions, those ids, the words) and returns that block's audio, at
  most ``units_per_block * samples_per_unit`` samples. What is generated beyond the budget stays
  queued in the item's state and is spoken by the following steps, including steps with nothing
  new (``step(None)``: a block of silence drains the queue); ``backlog(item)`` is the number of
  units still queued and ``reports[item]`` tells what the last step did (``StepReport``);
- ``flush(item=0)`` speaks the whole queue at once (the end of an episode);
- calling the object, ``speech_output(words, hidden, item)``, is ``DuplexSession``'s hook:
  ``step`` of item ``item`` (the session's ``reset(batch)`` starts a stream of its batch). The
  session calls it only for blocks that say something; a loop drains the backlog in the others
  with ``step(None)`` (``sa_moe.runtime.loop.run_episode`` does).

Subclasses implement ``_new_item(item)``, ``_enqueue(state, hidden, text_ids, words) -> units added``,
``_speak(state, n) -> float32 [n * samples_per_unit]`` and ``_pending(state) -> units``. The base
class is an ``nn.Module``, so a trained synthesizer's parameters are found by the trainer (its
``connector`` submodule is kind ``synthesizer_connector``, the rest ``synthesizer``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from sa_moe.errors import SaMoeError

#: float slack for ``unit_rate * block_seconds`` (25 * 0.48 = 12, not 11.999999)
_EPS = 1e-9


class SpeechOutputError(SaMoeError, ValueError):
    """A speech output used in a way it cannot work (names the value and the way out)."""


@dataclass
class StepReport:
    """What one ``step`` did for one item: units generated and queued, units spoken, the backlog
    left for later blocks (units), and the seconds it took."""

    new_units: int = 0
    spoken_units: int = 0
    backlog: int = 0
    seconds: float = 0.0


class SpeechOutput(nn.Module):
    """Base class of speech outputs (see the module docstring for the contract)."""

    #: the name the plugin registers under (for messages)
    name = "speech_output"

    def __init__(
        self, *, sample_rate: int = 16_000, unit_rate: float = 25.0, block_seconds: float = 1.0
    ) -> None:
        super().__init__()
        if sample_rate <= 0 or unit_rate <= 0:
            raise SpeechOutputError(
                f"{self.name}: sample_rate={sample_rate} and unit_rate={unit_rate} must be > 0"
            )
        spu = sample_rate / unit_rate
        if abs(spu - round(spu)) > 1e-6:
            raise SpeechOutputError(
                f"{self.name}: sample_rate {sample_rate} / unit_rate {unit_rate} = {spu:g} "
                "samples per unit; choose rates whose ratio is a whole number"
            )
        self.sample_rate = int(sample_rate)
        self.unit_rate = float(unit_rate)
        self.samples_per_unit = int(round(spu))
        self.block_seconds = self._check_block(block_seconds)
        self.batch = 0
        self._items: list[Any] = []
        self.reports: list[StepReport] = []

    # ---- the stream ---------------------------------------------------------------------------
    def _check_block(self, block_seconds: float) -> float:
        b = float(block_seconds)
        if not b > 0 or math.floor(self.unit_rate * b + _EPS) < 1:
            raise SpeechOutputError(
                f"{self.name}: block_seconds={block_seconds!r} gives no whole unit per block at "
                f"{self.unit_rate:g} units/s; blocks must last at least {1 / self.unit_rate:g} s"
            )
        return b

    @property
    def units_per_block(self) -> int:
        """The per-block budget: ``floor(unit_rate * block_seconds)`` units (25 at 1 s)."""
        return math.floor(self.unit_rate * self.block_seconds + _EPS)

    def start(self, batch: int = 1, *, block_seconds: float | None = None) -> None:
        """Begin a stream of ``batch`` items (``block_seconds``: the layout's block length)."""
        if int(batch) < 1:
            raise SpeechOutputError(f"{self.name}: start(batch={batch}); give batch >= 1")
        if block_seconds is not None:
            self.block_seconds = self._check_block(block_seconds)
        self.batch = int(batch)
        self.reset()

    def reset(self) -> None:
        """Forget every item's stream (queue, context); batch and block length stay."""
        self._items = [self._new_item(i) for i in range(self.batch)]
        self.reports = [StepReport() for _ in range(self.batch)]

    def stream_state(self, item: int = 0) -> Any:
        """Item ``item``'s streaming state (the subclass's object; for inspection and tests)."""
        if not self._items:
            self.start(1)
        if not 0 <= item < self.batch:
            raise SpeechOutputError(
                f"{self.name}: item {item} is outside the stream of {self.batch} item(s); call "
                f"start(batch) with the session's batch size"
            )
        return self._items[item]

    def backlog(self, item: int = 0) -> int:
        """Units queued for item ``item`` beyond what has been spoken."""
        return int(self._pending(self.stream_state(item)))

    @torch.no_grad()
    def step(
        self,
        hidden: torch.Tensor | None = None,
        text_ids: Any = None,
        *,
        words: str | None = None,
        item: int = 0,
    ) -> np.ndarray:
        """One block of item ``item``: queue what ``hidden`` [N, d] / ``text_ids`` [N] / ``words``
        say (nothing: a block of silence), speak at most ``units_per_block`` units; returns
        float32 ``[spoken * samples_per_unit]``."""
        t0 = time.perf_counter()
        st = self.stream_state(item)
        says = (hidden is not None and len(hidden) > 0) or bool(words and words.strip())
        if text_ids is not None and len(text_ids) > 0:
            says = True
        added = int(self._enqueue(st, hidden, text_ids, words)) if says else 0
        n = min(self.units_per_block, int(self._pending(st)))
        wave = self._speak(st, n) if n else np.zeros(0, dtype=np.float32)
        wave = np.asarray(wave, dtype=np.float32)
        self.reports[item] = StepReport(added, n, int(self._pending(st)), time.perf_counter() - t0)
        return wave

    @torch.no_grad()
    def flush(self, item: int = 0) -> np.ndarray:
        """Speak item ``item``'s whole backlog now; returns float32 ``[samples]``."""
        st = self.stream_state(item)
        n = int(self._pending(st))
        return np.asarray(self._speak(st, n) if n else np.zeros(0), dtype=np.float32)

    def forward(self, words: str, hidden: torch.Tensor | None, item: int = 0) -> np.ndarray:
        """``DuplexSession``'s hook ``(words, hidden [N, d], item) -> waveform``: ``step`` of item
        ``item`` of the stream (``text_ids`` from ``text_ids_for(words)``); the session starts
        the stream with its own batch (``reset``)."""
        if self._items and not 0 <= item < self.batch:
            raise SpeechOutputError(
                f"{self.name}: the session hook speaks for item {item}, but the stream has "
                f"{self.batch} item(s); start(batch) with the session's batch"
            )
        return self.step(hidden, self.text_ids_for(words), words=words, item=item)

    def text_ids_for(self, words: str) -> list[int] | None:
        """The text ids of ``words`` when the hook gives only words (default: None)."""
        return None

    # ---- what a subclass implements ------------------------------------------------------------
    def _new_item(self, item: int) -> Any:
        raise NotImplementedError

    def _enqueue(self, state: Any, hidden: Any, text_ids: Any, words: str | None) -> int:
        raise NotImplementedError

    def _speak(self, state: Any, n: int) -> np.ndarray:
        raise NotImplementedError

    def _pending(self, state: Any) -> int:
        raise NotImplementedError


def place_chunks(
    chunks: list[tuple[float, np.ndarray]], sample_rate: int, seconds: float | None = None
) -> np.ndarray:
    """One audio track from ``(start seconds, float32 chunk)`` pairs (later chunks overwrite
    nothing: overlaps are summed); ``seconds`` fixes the length (default: up to the last chunk)."""
    ends = [round(t * sample_rate) + len(c) for t, c in chunks]
    n = round(seconds * sample_rate) if seconds is not None else max(ends, default=0)
    track = np.zeros(max(n, max(ends, default=0)), dtype=np.float32)
    for t, c in chunks:
        s = round(t * sample_rate)
        track[s : s + len(c)] += np.asarray(c, dtype=np.float32)
    return track[:n] if seconds is not None else track
