"""Per-block stage timings and the session's real-time factor."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

STAGES = ("encode", "prefill", "decode", "evict")


class StageClock:
    """``with clock("prefill"): ...`` accumulates wall seconds per stage."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = dict.fromkeys(STAGES, 0.0)

    @contextlib.contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - t0


@dataclass
class LatencyReport:
    """Real-time factor (compute per block / block duration) over a session."""

    rtf: np.ndarray  # [blocks]
    stage_ms: dict[str, np.ndarray]  # stage -> [blocks] milliseconds
    block_seconds: float

    @classmethod
    def from_outputs(cls, outputs: Sequence) -> LatencyReport:
        """Build from a sequence of ``BlockOutput``."""
        if not outputs:
            raise ValueError("LatencyReport: no blocks to report on")
        rtf = np.array([o.realtime_factor for o in outputs])
        stages = {s: np.array([o.timings.get(s, 0.0) * 1e3 for o in outputs]) for s in STAGES}
        return cls(rtf, stages, outputs[0].block_seconds)

    @property
    def p50(self) -> float:
        return float(np.percentile(self.rtf, 50))

    @property
    def p90(self) -> float:
        return float(np.percentile(self.rtf, 90))

    @property
    def overruns(self) -> list[int]:
        """Blocks whose compute took longer than the block lasts."""
        return [int(i) for i in np.nonzero(self.rtf > 1.0)[0]]

    def summary(self) -> dict[str, float | list[int]]:
        """Plain numbers for a JSON record."""
        out: dict[str, float | list[int]] = {
            "realtime_factor_p50": self.p50,
            "realtime_factor_p90": self.p90,
            "block_ms_p50": float(np.percentile(self.rtf, 50) * self.block_seconds * 1e3),
            "block_ms_p90": float(np.percentile(self.rtf, 90) * self.block_seconds * 1e3),
            "overrun_blocks": self.overruns,
        }
        for s, v in self.stage_ms.items():
            out[f"{s}_ms_mean"] = float(v.mean())
        return out
