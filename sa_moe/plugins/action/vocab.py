"""Where FAST ids live inside an expert's vocabulary.

ELLSA / UniVLA put FAST ids at ``expert_id = last_id - fast_id`` with ``last_id = pad_id - 1``, so
the FAST vocabulary fills the ids just below the pad id, in reverse. Other layouts are an
ascending block just below a given id, or the last K ids of the vocabulary. All three are one
contiguous block of ``size`` ids; the mapping gives the allowed-id set for constrained decoding and
converts both ways, refusing ids outside the block.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sa_moe.errors import SaMoeError

SCHEMES = ("last_id_minus", "below", "last_k")


class VocabMappingError(SaMoeError, ValueError):
    """An id outside the mapped range, or a mapping that does not fit the expert's vocabulary."""


@dataclass(frozen=True)
class FastVocabMapping:
    """A contiguous block of ``size`` expert ids ``[first_id, first_id + size)`` holding FAST ids.

    reverse=False: ``expert_id = first_id + fast_id``; reverse=True: ``expert_id = last_id -
    fast_id``. expert_vocab_size (optional) is checked so the block fits the expert.
    """

    size: int
    first_id: int
    reverse: bool = False
    expert_vocab_size: int | None = None

    def __post_init__(self) -> None:
        if self.size <= 0:
            raise VocabMappingError(f"FastVocabMapping: size must be > 0, got {self.size}")
        if self.first_id < 0:
            raise VocabMappingError(
                f"FastVocabMapping: {self.size} FAST ids would start at expert id {self.first_id} "
                "< 0; the expert's vocabulary is too small or last_id/below_id is too low"
            )
        if self.expert_vocab_size is not None and self.last_id >= self.expert_vocab_size:
            raise VocabMappingError(
                f"FastVocabMapping: ids [{self.first_id}, {self.last_id}] exceed the expert's "
                f"vocabulary of {self.expert_vocab_size}; pick a lower last_id/below_id"
            )

    @property
    def last_id(self) -> int:
        """Highest expert id of the block."""
        return self.first_id + self.size - 1

    # -- constructors -------------------------------------------------------------------------
    @classmethod
    def last_id_minus(
        cls, last_id: int, size: int, *, expert_vocab_size: int | None = None
    ) -> FastVocabMapping:
        """ELLSA's layout: ``expert_id = last_id - fast_id`` (e.g. last_id = pad_id - 1)."""
        return cls(size, last_id - size + 1, True, expert_vocab_size)

    @classmethod
    def below(
        cls,
        below_id: int,
        size: int,
        *,
        reverse: bool = False,
        expert_vocab_size: int | None = None,
    ) -> FastVocabMapping:
        """The ``size`` ids just below ``below_id`` (exclusive): ``[below_id - size, below_id)``."""
        return cls(size, below_id - size, reverse, expert_vocab_size)

    @classmethod
    def last_k(
        cls, expert_vocab_size: int, size: int, *, reverse: bool = False
    ) -> FastVocabMapping:
        """The last ``size`` ids of a vocabulary of ``expert_vocab_size`` ids."""
        return cls(size, expert_vocab_size - size, reverse, expert_vocab_size)

    @classmethod
    def from_config(cls, scheme: str, size: int, **kwargs: Any) -> FastVocabMapping:
        """Build from a config.

        scheme "last_id_minus" (last_id=...), "below" (below_id=...) or "last_k"
        (expert_vocab_size=...); optional keys: reverse, expert_vocab_size.
        """
        if scheme == "last_id_minus":
            return cls.last_id_minus(kwargs["last_id"], size, **_only(kwargs, "expert_vocab_size"))
        if scheme == "below":
            return cls.below(
                kwargs["below_id"], size, **_only(kwargs, "reverse", "expert_vocab_size")
            )
        if scheme == "last_k":
            return cls.last_k(kwargs["expert_vocab_size"], size, **_only(kwargs, "reverse"))
        raise VocabMappingError(
            f"FastVocabMapping: unknown scheme {scheme!r}; choose one of {', '.join(SCHEMES)}"
        )

    # -- conversion ---------------------------------------------------------------------------
    @property
    def allowed_ids(self) -> np.ndarray:
        """Sorted expert ids [size] a constrained decoder may emit for FAST tokens."""
        return np.arange(self.first_id, self.first_id + self.size, dtype=np.int64)

    def __contains__(self, expert_id: object) -> bool:
        return (
            isinstance(expert_id, int | np.integer) and self.first_id <= expert_id <= self.last_id
        )

    def to_expert(self, fast_ids: Any) -> Any:
        """FAST ids (int, sequence, ndarray or torch tensor) -> expert ids of the same kind."""
        a = _as_array(fast_ids)
        bad = (a < 0) | (a >= self.size)
        if bad.any():
            raise VocabMappingError(
                f"FastVocabMapping.to_expert: FAST id {int(a[bad].flat[0])} is outside "
                f"[0, {self.size}); the tokenizer's vocabulary is larger than the mapped block"
            )
        out = self.last_id - a if self.reverse else self.first_id + a
        return _like(out, fast_ids)

    def to_fast(self, expert_ids: Any) -> Any:
        """Expert ids -> FAST ids; raises VocabMappingError naming the first id outside the block."""
        a = _as_array(expert_ids)
        bad = (a < self.first_id) | (a > self.last_id)
        if bad.any():
            raise VocabMappingError(
                f"FastVocabMapping.to_fast: expert id {int(a[bad].flat[0])} is not a FAST id "
                f"(those are [{self.first_id}, {self.last_id}]); constrain decoding to "
                "allowed_ids or strip boundary tokens first"
            )
        out = self.last_id - a if self.reverse else a - self.first_id
        return _like(out, expert_ids)

    def to_dict(self) -> dict:
        """JSON-ready form (inverse: ``FastVocabMapping(**d)``)."""
        return {
            "size": self.size,
            "first_id": self.first_id,
            "reverse": self.reverse,
            "expert_vocab_size": self.expert_vocab_size,
        }


def _only(kwargs: dict, *keys: str) -> dict:
    return {k: kwargs[k] for k in keys if k in kwargs}


def _as_array(ids: Any) -> np.ndarray:
    if hasattr(ids, "detach") and hasattr(ids, "cpu"):  # torch tensor
        return ids.detach().cpu().numpy().astype(np.int64)
    if isinstance(ids, int | np.integer):
        return np.asarray(ids, dtype=np.int64)
    if isinstance(ids, np.ndarray | Sequence):
        a = np.asarray(ids)
        if a.size and not np.issubdtype(a.dtype, np.integer):
            raise VocabMappingError(f"FastVocabMapping: ids must be integers, got dtype {a.dtype}")
        return a.astype(np.int64)
    raise VocabMappingError(
        f"FastVocabMapping: ids must be an int, a sequence, an ndarray or a tensor, got {type(ids)}"
    )


def _like(out: np.ndarray, ref: Any) -> Any:
    if hasattr(ref, "detach") and hasattr(ref, "cpu"):
        import torch

        return torch.as_tensor(out, dtype=ref.dtype, device=ref.device)
    if isinstance(ref, int | np.integer):
        return int(out)
    if isinstance(ref, np.ndarray):
        return out
    return out.tolist()
