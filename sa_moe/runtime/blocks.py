"""What goes into a session per block and what comes out."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from sa_moe.modality import Decoded


@dataclass
class BlockInput:
    """One block of input. audio: the user's channel [S] (or [B, S]) float in [-1, 1] at 16 kHz;
    obs: observation key -> array (the latest frame uint8 [H, W, 3], or a series of the block's
    readings [n, ...]; a leading batch dim when B > 1), as the env's observations name them."""

    audio: np.ndarray | torch.Tensor
    obs: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class ItemOutput:
    """What one batch item said and did in one block.

    outputs: output segment -> ``Decoded`` (ids, words, actions, problems); text: the words said
    ('' when silent); hidden: [n_words, hidden] states at the word positions (for speech output);
    actions: [T, D] to execute, or None when there is nothing to do or the arm is held; acting:
    a real (non-fill) action chunk is executed; cancelled: the arm is held after the cancel phrase;
    problems: every repair, named; audio: the speech output's chunk (None without one).
    """

    outputs: dict[str, Decoded]
    text: str
    silence: bool
    answer_ended: bool
    hidden: torch.Tensor | None
    actions: np.ndarray | None
    acting: bool
    cancelled: bool
    problems: list[str]
    audio: np.ndarray | None = None


@dataclass
class BlockOutput:
    """One block's outputs: per-item results, per-stage seconds and the real-time factor."""

    block: int
    items: list[ItemOutput]
    timings: dict[str, float]
    block_seconds: float

    @property
    def compute_seconds(self) -> float:
        return float(sum(self.timings.values()))

    @property
    def realtime_factor(self) -> float:
        """Compute time / block duration (< 1: faster than real time)."""
        return self.compute_seconds / self.block_seconds

    @property
    def overran(self) -> bool:
        return self.realtime_factor > 1.0
