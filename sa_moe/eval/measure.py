"""The measure of a metric: ``Metric`` (samples per episode key, value, n, 95% interval), the
rate and mean constructors, the QA judge's type and the word split of word error rates. A
module of its own so that every metric family (``metrics``, ``speech_out``) builds on it
without importing each other."""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from .stats import bootstrap_ci, ratio, wilson

Judge = Callable[[str, Sequence[str]], bool]
Key = tuple[str, int]


@dataclass
class Metric:
    """One number with its samples (episode key -> sample, see ``sa_moe.eval.stats``).

    kind: rate | mean | latency (CONVENTIONS ``metrics.json``); applies: False where the policy
    cannot be scored on it (the scripted demonstrator on speech), reported as n/a.
    """

    name: str
    kind: str
    samples: dict[Key, Any] = field(default_factory=dict)
    statistic: Callable[[Sequence[Any]], float | None] = ratio
    applies: bool = True

    @property
    def value(self) -> float | None:
        if not self.applies or not self.samples:
            return None
        return self.statistic(list(self.samples.values()))

    @property
    def n(self) -> int:
        """Episodes (blocks for a rate of blocks: its denominator)."""
        if not self.applies:
            return 0
        if self.kind == "rate":
            return int(sum(s[1] for s in self.samples.values()))
        return len(self.samples)

    @property
    def ci95(self) -> tuple[float, float] | None:
        if self.value is None:
            return None
        if self.kind == "rate":
            return wilson(sum(s[0] for s in self.samples.values()), self.n)
        return bootstrap_ci(list(self.samples.values()), self.statistic)

    def to_json(self) -> dict[str, Any]:
        """``{"value", "n", "ci95", "kind"}`` (value and ci95 null: n/a or no episodes)."""
        ci = self.ci95
        return {
            "value": self.value,
            "n": self.n,
            "ci95": None if ci is None else [ci[0], ci[1]],
            "kind": self.kind,
        }


def _rate(name: str, verdicts: Iterable[tuple[Key, bool]]) -> Metric:
    return Metric(name, "rate", {k: (float(bool(v)), 1.0) for k, v in verdicts})


def _mean(name: str, values: Iterable[tuple[Key, float]]) -> Metric:
    return Metric(name, "mean", {k: (float(v), 1.0) for k, v in values})


def _wer_words(text: str) -> list[str]:
    """Lower-case words of ``text`` for a word error rate (apostrophes joined, punctuation
    dropped)."""
    t = re.sub(r"['\u2019]", "", text.lower())
    return re.sub(r"[^\w]+", " ", t).split()


__all__ = ["Judge", "Key", "Metric"]
