"""Intervals for evaluation numbers: Wilson for rates, bootstrap for means and quantiles, and the
paired bootstrap for the difference of two runs on shared seeds (CONVENTIONS "Metrics").

Every statistic here is computed from *samples*, one per episode, so that any number can be traced
to its episodes and two runs can be paired by episode key:

- a ratio sample is ``(numerator, denominator)``: a rate's is ``(0|1, 1)``, a mean's ``(x, 1)``, a
  word error rate's ``(errors, reference words)``; the statistic is ``sum(num) / sum(den)``;
- a quantile sample is the list of one episode's block values; the statistic is the percentile of
  the pooled values (the bootstrap resamples episodes, since blocks of one episode are correlated).

Resampling is seeded (``seed=0``): the same samples always give the same interval.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

Z95 = 1.959963984540054
N_BOOT = 2000


def wilson(k: float, n: int, z: float = Z95) -> tuple[float, float] | None:
    """The Wilson score interval of ``k`` successes in ``n`` trials (None when ``n`` is 0)."""
    if n <= 0:
        return None
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (0.0 if k <= 0 else max(0.0, mid - half)), (1.0 if k >= n else min(1.0, mid + half))


def ratio(samples: Sequence[tuple[float, float]]) -> float | None:
    """``sum(num) / sum(den)`` of ratio samples (None when the denominator is 0)."""
    num = sum(float(s[0]) for s in samples)
    den = sum(float(s[1]) for s in samples)
    return num / den if den > 0 else None


class quantile:  # noqa: N801 - used like a function: quantile(90)(samples)
    """The statistic "``q``-th percentile of the pooled values" of quantile samples."""

    def __init__(self, q: float) -> None:
        self.q = float(q)
        self.__name__ = f"p{q:g}"

    def __call__(self, samples: Sequence[Sequence[float]]) -> float | None:
        values = [v for s in samples for v in s]
        return float(np.percentile(values, self.q)) if values else None

    def boot(self, samples: Sequence[Sequence[float]], idx: np.ndarray) -> np.ndarray:
        """The statistic of every resample ``idx`` [B, n] at once: the pooled values of a
        resample are the sorted values weighted by how often their episode was drawn; the
        percentile interpolates linearly as ``np.percentile`` does."""
        owner = np.concatenate([np.full(len(s), i) for i, s in enumerate(samples)]).astype(int)
        values = np.concatenate([np.asarray(s, dtype=np.float64) for s in samples])
        if not len(values):
            return np.full(len(idx), np.nan)
        order = np.argsort(values, kind="stable")
        values, owner = values[order], owner[order]
        rows = max(1, 2_000_000 // len(values))  # [rows, M] at a time: bounded memory
        if len(idx) > rows:
            return np.concatenate(
                [self.boot(samples, idx[i : i + rows]) for i in range(0, len(idx), rows)]
            )
        counts = np.zeros((len(idx), len(samples)))
        np.add.at(counts, (np.arange(len(idx))[:, None], idx), 1.0)
        cum = np.cumsum(counts[:, owner], axis=1)  # [B, M] pooled count up to each value
        total = cum[:, -1]
        h = (total - 1) * self.q / 100.0
        lo, hi = np.floor(h), np.ceil(h)

        def at(k: np.ndarray) -> np.ndarray:  # the k-th pooled value (0-based)
            pos = (cum <= k[:, None]).sum(1)
            return values[np.minimum(pos, len(values) - 1)]

        vlo, vhi = at(lo), at(hi)
        out = vlo + (h - lo) * (vhi - vlo)
        return np.where(total > 0, out, np.nan)


def _ratio_boot(samples: Sequence[tuple[float, float]], idx: np.ndarray) -> np.ndarray:
    arr = np.asarray(samples, dtype=np.float64).reshape(-1, 2)
    num, den = arr[:, 0][idx].sum(1), arr[:, 1][idx].sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def bootstrap_ci(
    samples: Sequence[Any],
    statistic: Callable[[Sequence[Any]], float | None] = ratio,
    *,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> tuple[float, float] | None:
    """The percentile-bootstrap 95% interval of ``statistic`` over resampled episodes."""
    n = len(samples)
    if n == 0:
        return None
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_boot, n))
    if statistic is ratio:
        boots = _ratio_boot(samples, idx)
    elif isinstance(statistic, quantile):
        boots = statistic.boot(samples, idx)
    else:
        boots = np.array([_nan(statistic([samples[i] for i in row])) for row in idx])
    boots = boots[np.isfinite(boots)]
    if not len(boots):
        return None
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return float(lo), float(hi)


def _nan(x: float | None) -> float:
    return float("nan") if x is None else float(x)


@dataclass(frozen=True)
class Difference:
    """``b - a`` on the ``n`` shared episode keys, with its paired-bootstrap 95% interval;
    ``significant`` is False when the interval contains 0 (or fewer than 2 pairs are shared)."""

    diff: float | None
    ci95: tuple[float, float] | None
    n: int

    @property
    def significant(self) -> bool:
        if self.ci95 is None or self.n < 2:
            return False
        lo, hi = self.ci95
        return not (lo <= 0.0 <= hi)


def paired_bootstrap(
    a: Mapping[Any, Any],
    b: Mapping[Any, Any],
    statistic: Callable[[Sequence[Any]], float | None] = ratio,
    *,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> Difference:
    """``statistic(b) - statistic(a)`` over the keys both hold (episode keys: task and seed),
    resampling the shared keys together so that each replicate compares the same episodes."""
    keys = sorted(set(a) & set(b), key=repr)
    if not keys:
        return Difference(None, None, 0)
    sa, sb = [a[k] for k in keys], [b[k] for k in keys]
    va, vb = statistic(sa), statistic(sb)
    diff = None if va is None or vb is None else vb - va
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(keys), size=(n_boot, len(keys)))
    if statistic is ratio:
        boots = _ratio_boot(sb, idx) - _ratio_boot(sa, idx)
    elif isinstance(statistic, quantile):
        boots = statistic.boot(sb, idx) - statistic.boot(sa, idx)
    else:
        boots = np.array(
            [
                _nan(statistic([sb[i] for i in row])) - _nan(statistic([sa[i] for i in row]))
                for row in idx
            ]
        )
    boots = boots[np.isfinite(boots)]
    if diff is None or not len(boots):
        return Difference(diff, None, len(keys))
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return Difference(diff, (float(lo), float(hi)), len(keys))
