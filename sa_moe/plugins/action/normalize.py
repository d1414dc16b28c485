"""Quantile normalisation of robot actions to [-1, 1] and back (LIBERO / UniVLA convention).

``normalize(a) = clip(2 * (a - q01) / (q99 - q01) - 1, -1, 1)`` per action dimension and
``unnormalize(a) = 0.5 * (a + 1) * (q99 - q01) + q01``; the gripper dimension can be binarised to
+-1 on the way out (LIBERO: -1 open, +1 close).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sa_moe.errors import SaMoeError

NORMALIZER_FILE = "normalizer.json"


class NormalizerError(SaMoeError, ValueError):
    """Bad statistics or bad input shape for a QuantileNormalizer."""


@dataclass
class QuantileNormalizer:
    """Per-dimension quantile statistics.

    q01, q99: float arrays [D] (the low and high quantiles fitted on data).
    gripper_dim: index of the gripper dimension (None: no gripper); binarize_gripper: map that
    dimension to +-1 (sign of the normalised value, 0 -> -1) in ``unnormalize``.
    """

    q01: np.ndarray
    q99: np.ndarray
    gripper_dim: int | None = None
    binarize_gripper: bool = False
    q_low: float = 0.01
    q_high: float = 0.99

    def __post_init__(self) -> None:
        self.q01 = np.asarray(self.q01, dtype=np.float64).reshape(-1)
        self.q99 = np.asarray(self.q99, dtype=np.float64).reshape(-1)
        if self.q01.shape != self.q99.shape:
            raise NormalizerError(
                f"QuantileNormalizer: q01 has {self.q01.shape[0]} dims but q99 has "
                f"{self.q99.shape[0]}; both must give one value per action dimension"
            )
        if not (np.all(np.isfinite(self.q01)) and np.all(np.isfinite(self.q99))):
            raise NormalizerError(
                "QuantileNormalizer: q01/q99 contain NaN or inf; refit on finite data"
            )
        if np.any(self.q99 < self.q01):
            bad = np.nonzero(self.q99 < self.q01)[0].tolist()
            raise NormalizerError(
                f"QuantileNormalizer: q99 < q01 in dims {bad}; pass the low quantile as q01"
            )
        if self.gripper_dim is not None and not (0 <= self.gripper_dim < self.dim):
            raise NormalizerError(
                f"QuantileNormalizer: gripper_dim={self.gripper_dim} is outside [0, {self.dim}); "
                "pass the index of the gripper dimension or None"
            )
        if self.binarize_gripper and self.gripper_dim is None:
            raise NormalizerError(
                "QuantileNormalizer: binarize_gripper=True needs gripper_dim (e.g. 6 for LIBERO)"
            )

    @property
    def dim(self) -> int:
        """Number of action dimensions D."""
        return int(self.q01.shape[0])

    @classmethod
    def fit(
        cls,
        actions: np.ndarray,
        *,
        q_low: float = 0.01,
        q_high: float = 0.99,
        gripper_dim: int | None = None,
        binarize_gripper: bool = False,
    ) -> QuantileNormalizer:
        """Fit q_low/q_high quantiles per dimension on actions [..., D] (any leading shape)."""
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim < 1 or a.size == 0:
            raise NormalizerError(
                f"QuantileNormalizer.fit: need actions [..., D], got shape {a.shape}"
            )
        if not 0.0 <= q_low < q_high <= 1.0:
            raise NormalizerError(
                f"QuantileNormalizer.fit: need 0 <= q_low < q_high <= 1, got {q_low}, {q_high}"
            )
        flat = a.reshape(-1, a.shape[-1])
        if not np.all(np.isfinite(flat)):
            raise NormalizerError("QuantileNormalizer.fit: actions contain NaN or inf")
        q01, q99 = np.quantile(flat, [q_low, q_high], axis=0)
        return cls(q01, q99, gripper_dim, binarize_gripper, q_low, q_high)

    def _check(self, a: np.ndarray, what: str) -> np.ndarray:
        a = np.asarray(a, dtype=np.float64)
        if a.ndim < 1 or a.shape[-1] != self.dim:
            raise NormalizerError(
                f"QuantileNormalizer.{what}: expected actions [..., {self.dim}], got {a.shape}"
            )
        return a

    def normalize(self, actions: np.ndarray) -> np.ndarray:
        """Raw actions [..., D] -> normalised [..., D] in [-1, 1] (clipped).

        Dimensions with q99 == q01 (constant in the data) map to 0.
        """
        a = self._check(actions, "normalize")
        span = self.q99 - self.q01
        safe = np.where(span > 0, span, 1.0)
        out = np.where(span > 0, 2.0 * (a - self.q01) / safe - 1.0, 0.0)
        return np.clip(out, -1.0, 1.0)

    def unnormalize(self, actions: np.ndarray) -> np.ndarray:
        """Normalised actions [..., D] -> raw: ``0.5 * (a + 1) * (q99 - q01) + q01``.

        With binarize_gripper the gripper dimension becomes +1 where a > 0 else -1.
        """
        a = self._check(actions, "unnormalize")
        out = 0.5 * (a + 1.0) * (self.q99 - self.q01) + self.q01
        if self.binarize_gripper:
            assert self.gripper_dim is not None
            out[..., self.gripper_dim] = np.where(a[..., self.gripper_dim] > 0, 1.0, -1.0)
        return out

    def to_dict(self) -> dict:
        """JSON-ready statistics."""
        return {
            "q01": self.q01.tolist(),
            "q99": self.q99.tolist(),
            "gripper_dim": self.gripper_dim,
            "binarize_gripper": self.binarize_gripper,
            "q_low": self.q_low,
            "q_high": self.q_high,
        }

    @classmethod
    def from_dict(cls, d: dict) -> QuantileNormalizer:
        """Inverse of ``to_dict``."""
        return cls(
            np.asarray(d["q01"]),
            np.asarray(d["q99"]),
            d.get("gripper_dim"),
            bool(d.get("binarize_gripper", False)),
            float(d.get("q_low", 0.01)),
            float(d.get("q_high", 0.99)),
        )

    def save(self, directory: str | Path) -> Path:
        """Write ``normalizer.json`` into directory; returns its path."""
        path = Path(directory) / NORMALIZER_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2))
        return path

    @classmethod
    def load(cls, directory: str | Path) -> QuantileNormalizer:
        """Read ``normalizer.json`` from directory."""
        path = Path(directory) / NORMALIZER_FILE
        if not path.is_file():
            raise NormalizerError(f"QuantileNormalizer.load: no {NORMALIZER_FILE} in {directory}")
        return cls.from_dict(json.loads(path.read_text()))
