"""Wall-clock pacing of one visitor's stream: the mic's samples by position, typed speech, and
the utterances an ASR transcribes.

The page sends each block of mic samples with its position in the stream. ``MicInput`` keeps
them per block: a block is ready when all its samples are in, or at its deadline (its end on the
wall clock plus a grace for the network), when the missing samples are filled with silence and
counted. Samples that arrive for a block already played are dropped and counted; samples too far
ahead (``max_ahead`` blocks) as well, so a visitor cannot grow the server's memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class AudioCounts:
    """The audio-in accounting of a stream (samples; shown on the page, kept in the record)."""

    received: int = 0
    filled: int = 0  # missing at a block's deadline: played as silence
    filled_blocks: int = 0
    late: int = 0  # arrived after their block was played: dropped
    ahead: int = 0  # arrived more than max_ahead blocks early: dropped
    skipped_blocks: int = 0  # blocks the server skipped to catch up with the wall clock

    def to_json(self) -> dict[str, int]:
        return dict(self.__dict__)


class MicInput:
    """Mic samples by stream position, taken one block at a time."""

    def __init__(self, block_n: int, max_ahead: int = 4) -> None:
        self.block_n, self.max_ahead = int(block_n), int(max_ahead)
        self.next = 0  # the block taken next
        self.buf: dict[int, np.ndarray] = {}
        self.mask: dict[int, np.ndarray] = {}
        self.done_at: dict[int, float] = {}  # block -> when its last missing sample arrived
        self.counts = AudioCounts()

    def add(self, start: int, samples: np.ndarray, now: float) -> None:
        """Samples ``[n]`` whose first is stream sample ``start``, arrived at ``now``."""
        n, B = len(samples), self.block_n
        self.counts.received += n
        pos = 0
        while pos < n:
            s = start + pos
            k, off = divmod(s, B)
            take = min(B - off, n - pos)
            if k < self.next:
                self.counts.late += take
            elif k >= self.next + self.max_ahead:
                self.counts.ahead += take
            else:
                if k not in self.buf:
                    self.buf[k] = np.zeros(B, np.float32)
                    self.mask[k] = np.zeros(B, bool)
                self.buf[k][off : off + take] = samples[pos : pos + take]
                self.mask[k][off : off + take] = True
                if k not in self.done_at and self.mask[k].all():
                    self.done_at[k] = now
            pos += take

    def ready(self, k: int) -> bool:
        """Whether every sample of block ``k`` is in."""
        return k in self.done_at

    def take(self, k: int) -> tuple[np.ndarray, int, float | None]:
        """Block ``k`` (``[block_n]``, silence where samples are missing), the number of filled
        samples and when its last sample arrived (None when it never completed)."""
        chunk = self.buf.pop(k, None)
        mask = self.mask.pop(k, None)
        done = self.done_at.pop(k, None)
        filled = self.block_n if mask is None else int((~mask).sum())
        if chunk is None:
            chunk = np.zeros(self.block_n, np.float32)
        self.counts.filled += filled
        self.counts.filled_blocks += filled > 0
        self.next = k + 1
        return chunk, filled, done

    def skip(self, k: int) -> None:
        """Drop block ``k`` unplayed (the server catches up with the wall clock)."""
        mask = self.mask.pop(k, None)
        self.buf.pop(k, None)
        self.done_at.pop(k, None)
        self.counts.late += 0 if mask is None else int(mask.sum())
        self.counts.skipped_blocks += 1
        self.next = k + 1


class StreamClock:
    """When block ``k`` of the mic stream ends on the server's clock: ``t0 + (k + 1) * block_s``.

    Anchored by the first frame (its last sample is taken to arrive with no delay), then it
    follows the arrivals: a block that completes earlier than the anchor says moves it there at
    once, a later one 10% of the way (browser and server clocks drift); a frame whose samples all
    came after their block was played moves it to that frame at once. So a lasting rise in the
    page's latency above the grace costs one block, not the rest of the visit.
    """

    def __init__(self, block_s: float, sample_rate: int) -> None:
        self.block_s, self.rate = float(block_s), int(sample_rate)
        self.t0: float | None = None

    def frame(self, now: float, end_sample: int, late: bool, next_block: int = 0) -> None:
        """A frame whose last sample is stream sample ``end_sample - 1`` arrived at ``now``;
        ``late``: every sample of it was for a block already played (``next_block`` is the next
        unplayed one: the anchor never puts its start after ``now``, so a resent old frame
        cannot move the stream into the future)."""
        at = now - end_sample / self.rate  # the anchor under which it came just in time
        if self.t0 is None:
            self.t0 = at
        elif late and at > self.t0:
            self.t0 = min(at, now - next_block * self.block_s)

    def completed(self, k: int, done: float) -> None:
        """Block ``k``'s last missing sample arrived at ``done``."""
        at = done - (k + 1) * self.block_s
        if self.t0 is None or at < self.t0:
            self.t0 = at
        else:
            self.t0 += 0.1 * (at - self.t0)

    def deadline(self, k: int, grace: float) -> float:
        """When block ``k`` is played at the latest (silence filling what is missing)."""
        assert self.t0 is not None, "the clock is anchored by the first frame or by the start"
        return self.t0 + (k + 1) * self.block_s + grace


@dataclass
class TypedSpeech:
    """Typed words spoken by the user's voice (espeak) into the stream, after one another."""

    block_n: int
    queue: list[tuple[int, np.ndarray, str]] = field(
        default_factory=list
    )  # (start sample, wave, text)
    end: int = 0  # where the last queued utterance ends (stream samples)

    def add(self, wave: np.ndarray, text: str, now_sample: int) -> int:
        """Queue ``wave`` to start at ``now_sample`` or after what is queued; returns its start."""
        start = max(int(now_sample), self.end)
        self.queue.append((start, np.asarray(wave, dtype=np.float32), text))
        self.end = start + len(wave)
        return start

    def take(self, k: int) -> tuple[np.ndarray | None, list[tuple[int, int, str]]]:
        """Block ``k``'s typed audio (None: nothing) and the (first block, end block, text) of
        each utterance that starts in it."""
        B = self.block_n
        lo, hi = k * B, (k + 1) * B
        out, started = None, []
        for start, wave, text in self.queue:
            end = start + len(wave)
            if end <= lo or start >= hi:
                continue
            if out is None:
                out = np.zeros(B, np.float32)
            a, b = max(start, lo), min(end, hi)
            out[a - lo : b - lo] += wave[a - start : b - start]
            if lo <= start < hi:
                started.append((k, -(-end // B), text))
        self.queue = [q for q in self.queue if q[0] + len(q[1]) > hi]
        return out, started


class Utterances:
    """Blocks of mic speech grouped into utterances for the ASR: an utterance starts at a block
    whose peak passes ``threshold`` and ends at the first quiet block (or after ``max_blocks``)."""

    def __init__(self, threshold: float = 0.02, max_blocks: int = 12) -> None:
        self.threshold, self.max_blocks = float(threshold), int(max_blocks)
        self.first: int | None = None
        self.parts: list[np.ndarray] = []

    def add(self, k: int, chunk: np.ndarray) -> tuple[int, int, np.ndarray] | None:
        """Block ``k``'s mic audio; returns (first block, end block, audio) when an utterance
        ended with it."""
        voiced = bool(len(chunk)) and float(np.abs(chunk).max()) > self.threshold
        if voiced:
            if self.first is None:
                self.first = k
            self.parts.append(np.asarray(chunk, dtype=np.float32))
            if len(self.parts) < self.max_blocks:
                return None
        if self.first is None:
            return None
        out = (self.first, self.first + len(self.parts), np.concatenate(self.parts))
        self.first, self.parts = None, []
        return out
