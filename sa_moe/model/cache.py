"""UnifiedKVCache: one KV cache shared by every expert of an SA-MoE model.

Per layer it holds K/V *after* each expert's RoPE, for every cached row of every expert, plus
per-row metadata (absolute position, expert, time block, segment tag, validity). Positions come
from the caller, never from the number of rows, so evicting rows never shifts RoPE.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import torch


@dataclass
class RowMeta:
    """Metadata of the cached rows, each a tensor [B, N] (N = rows held)."""

    position: torch.Tensor
    expert: torch.Tensor
    block: torch.Tensor
    segment: torch.Tensor
    valid: torch.Tensor


class UnifiedKVCache:
    """K/V rows of all experts in sequence order, with metadata for windowed eviction.

    Storage per layer: ``k, v`` of shape [B, n_kv_heads, capacity, head_dim]; the first ``len(self)``
    rows are in use (capacity grows by doubling, so appending one block costs O(block)).
    """

    def __init__(
        self,
        num_layers: int,
        batch_size: int,
        num_kv_heads: int,
        head_dim: int,
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
        capacity: int = 256,
    ) -> None:
        self.num_layers = num_layers
        self.batch_size = batch_size
        shape = (batch_size, num_kv_heads, capacity, head_dim)
        self._k = [torch.zeros(shape, dtype=dtype, device=device) for _ in range(num_layers)]
        self._v = [torch.zeros(shape, dtype=dtype, device=device) for _ in range(num_layers)]
        z = torch.zeros(batch_size, capacity, dtype=torch.long, device=device)
        self._meta = {n: z.clone() for n in ("position", "expert", "block", "segment")}
        self._valid = torch.zeros(batch_size, capacity, dtype=torch.bool, device=device)
        self._len = 0
        self._read_only = False
        #: next absolute position per batch item [B]; advanced by every write
        self.next_position = torch.zeros(batch_size, dtype=torch.long, device=device)

    # ---- inspection ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._len

    @property
    def meta(self) -> RowMeta:
        n = self._len
        m = {k: v[:, :n] for k, v in self._meta.items()}
        return RowMeta(valid=self._valid[:, :n], **m)

    def nbytes(self) -> int:
        """Bytes of K/V held for the rows in use (what the attention reads)."""
        per_row = sum(k[:, :, :1].numel() * k.element_size() for k in self._k) * 2
        return per_row * self._len

    def allocated_bytes(self) -> int:
        """Bytes allocated, including spare capacity and metadata."""
        kv = sum(t.numel() * t.element_size() for t in self._k + self._v)
        meta = sum(t.numel() * t.element_size() for t in self._meta.values())
        return kv + meta + self._valid.numel()

    @property
    def read_only(self) -> bool:
        return self._read_only

    @contextlib.contextmanager
    def frozen(self) -> Iterator[UnifiedKVCache]:
        """Context in which forwards read the cache but write nothing."""
        prev, self._read_only = self._read_only, True
        try:
            yield self
        finally:
            self._read_only = prev

    # ---- the attention's side -----------------------------------------------------------------
    def kv(
        self, layer: int, k_new: torch.Tensor, v_new: torch.Tensor, write: bool
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Cached rows followed by the new ones: [B, n_kv, len + T, head_dim] each.

        With ``write`` the new rows are stored in place (committed by ``commit``); without it the
        cache is untouched.
        """
        n, t = self._len, k_new.shape[2]
        if not write:
            return (
                torch.cat([self._k[layer][:, :, :n], k_new], 2),
                torch.cat([self._v[layer][:, :, :n], v_new], 2),
            )
        self._reserve(n + t)
        self._k[layer][:, :, n : n + t] = k_new.detach()
        self._v[layer][:, :, n : n + t] = v_new.detach()
        if k_new.requires_grad or v_new.requires_grad:  # keep the new rows in the autograd graph
            return (
                torch.cat([self._k[layer][:, :, :n], k_new], 2),
                torch.cat([self._v[layer][:, :, :n], v_new], 2),
            )
        return self._k[layer][:, :, : n + t], self._v[layer][:, :, : n + t]

    def commit(
        self,
        position: torch.Tensor,
        expert: torch.Tensor,
        valid: torch.Tensor,
        block: torch.Tensor | None = None,
        segment: torch.Tensor | None = None,
    ) -> None:
        """Record the metadata [B, T] of the rows just written by every layer."""
        n, t = self._len, position.shape[1]
        self._reserve(n + t)
        zeros = torch.zeros_like(position)
        for name, val in (
            ("position", position),
            ("expert", expert),
            ("block", zeros if block is None else block),
            ("segment", zeros if segment is None else segment),
        ):
            self._meta[name][:, n : n + t] = val
        self._valid[:, n : n + t] = valid
        last = torch.where(valid, position + 1, torch.zeros_like(position)).amax(1)
        self.next_position = torch.maximum(self.next_position, last)
        self._len = n + t

    def _reserve(self, rows: int) -> None:
        cap = self._k[0].shape[2] if self._k else 0
        if rows <= cap:
            return
        new_cap = max(rows, 2 * cap)

        def grow(t: torch.Tensor, dim: int) -> torch.Tensor:
            pad = list(t.shape)
            pad[dim] = new_cap - cap
            return torch.cat([t, t.new_zeros(pad)], dim)

        self._k = [grow(t, 2) for t in self._k]
        self._v = [grow(t, 2) for t in self._v]
        self._meta = {k: grow(v, 1) for k, v in self._meta.items()}
        self._valid = grow(self._valid, 1)

    # ---- editing ------------------------------------------------------------------------------
    def evict(self, keep: Callable[[RowMeta], torch.Tensor] | torch.Tensor) -> int:
        """Drop rows for which ``keep`` (a bool [B, N], or a predicate over ``RowMeta``) is False.

        A row dropped for some batch items but kept for others stays, marked invalid for the
        former. Positions of the remaining rows are unchanged. Returns the number of rows removed.
        """
        if self._read_only:
            raise RuntimeError("UnifiedKVCache.evict: the cache is read-only (inside frozen())")
        meta = self.meta
        mask = keep(meta) if callable(keep) else keep
        if mask.shape != meta.valid.shape or mask.dtype != torch.bool:
            raise ValueError(
                f"UnifiedKVCache.evict: keep must be a bool tensor of shape "
                f"{tuple(meta.valid.shape)} (batch, rows), got {mask.dtype} {tuple(mask.shape)}"
            )
        mask = mask & meta.valid
        cols = mask.any(0).nonzero().squeeze(1)
        removed = self._len - cols.numel()
        if removed:
            self._gather(cols, mask[:, cols])
        else:
            self._valid[:, : self._len] = mask
        return removed

    def crop(self, length: int) -> None:
        """Keep only the first ``length`` rows (e.g. to undo a speculative decode)."""
        if not 0 <= length <= self._len:
            raise ValueError(f"UnifiedKVCache.crop: length {length} not in [0, {self._len}]")
        self._valid[:, length : self._len] = False
        self._len = length
        pos = self._meta["position"][:, :length]
        last = torch.where(self._valid[:, :length], pos + 1, torch.zeros_like(pos))
        self.next_position = last.amax(1) if length else torch.zeros_like(self.next_position)

    def _gather(self, cols: torch.Tensor, valid: torch.Tensor) -> None:
        n = cols.numel()
        for store in (self._k, self._v):
            for i, t in enumerate(store):
                t[:, :, :n] = t.index_select(2, cols)
                store[i] = t
        for t in self._meta.values():
            t[:, :n] = t.index_select(1, cols)
        self._valid[:, :n] = valid
        self._valid[:, n:] = False
        self._len = n

    def clone(self) -> UnifiedKVCache:
        """An independent copy (for branching or speculative decodes)."""
        other = object.__new__(UnifiedKVCache)
        other.__dict__.update(self.__dict__)
        n = max(self._len, 1)
        other._k = [t[:, :, :n].clone() for t in self._k]
        other._v = [t[:, :, :n].clone() for t in self._v]
        other._meta = {k: v[:, :n].clone() for k, v in self._meta.items()}
        other._valid = self._valid[:, :n].clone()
        other.next_position = self.next_position.clone()
        other._read_only = False
        return other

    fork = clone
