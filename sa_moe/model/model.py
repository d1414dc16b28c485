"""SAMoE: N experts joined by one self-attention at every layer (Self-Attention Mixture-of-Experts)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from sa_moe.errors import SaMoeError

from .attention import Routing, joint_layer
from .cache import UnifiedKVCache
from .expert import Expert, Geometry

IGNORE_INDEX = -100


class ExpertGeometryError(SaMoeError, ValueError):
    """Experts whose attention geometry differs cannot share one attention."""


@dataclass
class SAMoEOutput:
    """Per-expert outputs, each in row-major (b, t) order of that expert's positions.

    logits[e]: [N_e, vocab_e] (empty [0, vocab_e] when return_logits=False);
    hidden_states[e]: [N_e, hidden_e] after expert e's final norm;
    index[e]: LongTensor [N_e], flat positions (b * T + t) of those rows; loss: scalar or None.
    """

    logits: list[torch.Tensor]
    hidden_states: list[torch.Tensor]
    index: list[torch.Tensor]
    loss: torch.Tensor | None = None
    shape: tuple[int, int] = field(default=(0, 0))


class ModelInputError(SaMoeError, ValueError):
    """Inputs to ``SAMoE.forward`` that do not fit together (names the tensor and the fix)."""


class SAMoE(nn.Module):
    """Experts of one attention geometry joined by a shared attention at every layer.

    ``forward`` takes one token stream with a route id per token; each expert processes only its
    own tokens. See ``forward`` for the tensor contract.
    """

    def __init__(self, experts: Sequence[Expert]) -> None:
        super().__init__()
        if not experts:
            raise ValueError("SAMoE needs at least one expert")
        names = [e.name for e in experts]
        if len(set(names)) != len(names):
            raise ValueError(f"SAMoE: expert names must be unique, got {names}")
        ref = experts[0]
        for other in experts[1:]:
            for fld in Geometry.__dataclass_fields__:
                a, b = getattr(ref.geometry, fld), getattr(other.geometry, fld)
                if a != b:
                    raise ExpertGeometryError(
                        f"experts {ref.name!r} and {other.name!r} differ in {fld} ({a} vs {b}); "
                        "SA-MoE joins experts whose attention geometry (layers, attention heads, "
                        "KV heads, head size) matches; hidden and MLP sizes may differ"
                    )
        self.experts = nn.ModuleList(experts)
        self.geometry = ref.geometry

    # ---- helpers ------------------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        return [e.name for e in self.experts]

    def expert_index(self, name: str) -> int:
        """Index of the expert called ``name``."""
        if name not in self.names:
            raise KeyError(f"no expert {name!r}; experts: {self.names}")
        return self.names.index(name)

    def new_cache(self, batch_size: int = 1, capacity: int = 256) -> UnifiedKVCache:
        """An empty UnifiedKVCache matching this model's geometry, dtype and device."""
        p = next(self.parameters())
        g = self.geometry
        return UnifiedKVCache(
            g.num_hidden_layers,
            batch_size,
            g.num_key_value_heads,
            g.head_dim,
            dtype=p.dtype,
            device=p.device,
            capacity=capacity,
        )

    def evict_out_of_window(self, cache: UnifiedKVCache) -> int:
        """Drop the cached rows that no later query can see; returns how many were removed.

        Only when every layer of every expert has a sliding window: positions only grow, so a
        row at position p is invisible to every query at ``cache.next_position`` or later once
        ``next_position - p >= `` the largest window. With any full-attention layer, nothing is
        dropped (0).
        """
        windows = [s.window for e in self.experts for s in e.architecture.layers]
        if not windows or any(w is None for w in windows):
            return 0
        widest = max(windows)
        return cache.evict(lambda m: cache.next_position[:, None] - m.position < widest)

    # ---- forward ------------------------------------------------------------------------------
    def _check_inputs(self, ids, positions, mask, labels, cache, update_cache) -> None:
        """Refuse inputs that would run and be wrong (before any compute)."""
        bsz, seq = ids.shape
        if seq == 0:
            raise ModelInputError(
                "SAMoE.forward: an empty sequence (T = 0); give at least one token per item"
            )
        for name, t in (("position_ids", positions), ("attention_mask", mask), ("labels", labels)):
            if t is not None and tuple(t.shape) != (bsz, seq):
                raise ModelInputError(
                    f"SAMoE.forward: {name} has shape {tuple(t.shape)}, input_ids {(bsz, seq)}; "
                    f"give one {name[:-1] if name.endswith('s') else name} per token"
                )
        valid = None if mask is None else mask.bool()
        if labels is not None and valid is not None and bool(((labels != -100) & ~valid).any()):
            raise ModelInputError(
                "SAMoE.forward: labels on padding positions (attention_mask 0); set them to -100"
            )
        if cache is None:
            return
        if cache.batch_size != bsz:
            raise ModelInputError(
                f"SAMoE.forward: the cache holds {cache.batch_size} item(s), the inputs {bsz}; "
                "start a cache of this batch size (model.new_cache(B))"
            )
        if cache.num_layers != self.geometry.num_hidden_layers:
            raise ModelInputError(
                f"SAMoE.forward: the cache has {cache.num_layers} layers, the model "
                f"{self.geometry.num_hidden_layers}; it belongs to another model (model.new_cache)"
            )
        if positions is not None and update_cache and not cache.read_only:
            live = torch.ones_like(ids, dtype=torch.bool) if valid is None else valid
            back = live & (positions < cache.next_position[:, None])
            if bool(back.any()):
                b = int(back.nonzero()[0, 0])
                raise ModelInputError(
                    f"SAMoE.forward: item {b} gets position {int(positions[back][0])} but the cache "
                    f"already holds positions up to {int(cache.next_position[b]) - 1}; positions only "
                    "grow (crop or evict the cache, or start a new one, to go back)"
                )

    def forward(
        self,
        input_ids: torch.Tensor,
        expert_ids: torch.Tensor,
        position_ids: torch.Tensor | None = None,
        attention_mask: torch.Tensor | None = None,
        *,
        embed_mask: torch.Tensor | None = None,
        embeds: dict[int, torch.Tensor] | None = None,
        attn_mask: torch.Tensor | None = None,
        cache: UnifiedKVCache | None = None,
        update_cache: bool = True,
        block_ids: torch.Tensor | None = None,
        segment_ids: torch.Tensor | None = None,
        labels: torch.Tensor | None = None,
        return_logits: bool = True,
    ) -> SAMoEOutput:
        """Run the joined experts over one interleaved sequence.

        input_ids, expert_ids: LongTensor [B, T] (ids in the routed expert's vocabulary).
        position_ids: [B, T] shared token index (default: arange(T), after the cache's
        ``next_position`` when a cache is given). attention_mask: [B, T], 1 = real, 0 = padding.
        embed_mask: bool [B, T], True where the input vector is precomputed; embeds[e]:
        [M_e, hidden_e] vectors for expert e's embed_mask positions in row-major order (their
        input_ids are ignored). attn_mask: bool [B, T, T] extra restriction among the new tokens
        (True = may attend), combined with causality. cache: a UnifiedKVCache to attend to and
        (unless ``update_cache=False`` or the cache is frozen) append to; block_ids/segment_ids
        [B, T] are stored as row metadata. labels: [B, T] targets aligned with the logits (the
        target of the logits at (b, t), in expert_ids[b, t]'s vocabulary; -100 = ignore).
        """
        if input_ids.shape != expert_ids.shape or input_ids.dim() != 2:
            raise ValueError(
                f"input_ids and expert_ids must both be [B, T], got {tuple(input_ids.shape)} and "
                f"{tuple(expert_ids.shape)}"
            )
        n_exp = len(self.experts)
        if expert_ids.numel() and (expert_ids.min() < 0 or expert_ids.max() >= n_exp):
            raise ValueError(
                f"expert_ids must lie in [0, {n_exp}) for experts {self.names}, got values in "
                f"[{int(expert_ids.min())}, {int(expert_ids.max())}]"
            )
        bsz, seq = input_ids.shape
        dev = input_ids.device
        self._check_inputs(input_ids, position_ids, attention_mask, labels, cache, update_cache)
        if position_ids is None:
            position_ids = torch.arange(seq, device=dev).expand(bsz, seq)
            if cache is not None:
                position_ids = position_ids + cache.next_position[:, None]
        routing = Routing.build(expert_ids, n_exp)
        flat_ids = input_ids.reshape(-1)
        flat_pos = position_ids.reshape(-1)

        hidden, tables = [], []
        for e, (expert, idx) in enumerate(zip(self.experts, routing.index, strict=True)):
            ids_e = flat_ids.index_select(0, idx)
            emb_e = None if embed_mask is None else embed_mask.reshape(-1).index_select(0, idx)
            bad = (ids_e < 0) | (ids_e >= expert.vocab_size)
            if emb_e is not None:
                bad = bad & ~emb_e
                ids_e = ids_e.masked_fill(emb_e, 0)
            if bool(bad.any()):
                raise ValueError(
                    f"expert {expert.name!r}: input ids {ids_e[bad][:5].tolist()} outside its "
                    f"vocabulary [0, {expert.vocab_size}); route each token to the expert whose "
                    "vocabulary it uses"
                )
            h = expert.embed(ids_e)
            if emb_e is not None:
                h = self._insert_embeds(h, e, emb_e, embeds)
            h = expert.architecture.embed_inputs(expert.hf_model, h)
            hidden.append(h)
            # rope tables per kind (layer type), from the expert's own rotary module
            tables.append(
                expert.architecture.rope(expert.hf_model, h, flat_pos.index_select(0, idx))
                if routing.counts[e]
                else {}
            )

        valid = (
            torch.ones(bsz, seq, dtype=torch.bool, device=dev)
            if attention_mask is None
            else attention_mask.bool()
        )
        mask = self._mask(valid, attn_mask, cache)
        causal = mask is None and (cache is None or len(cache) == 0)
        write = cache is not None and update_cache and not cache.read_only
        dropout = float(getattr(self.experts[0].config, "attention_dropout", 0.0) or 0.0)
        dropout = dropout if self.training else 0.0
        archs = [e.architecture for e in self.experts]
        windowed: dict[tuple, tuple[torch.Tensor | None, bool]] = {}
        for li in range(self.geometry.num_hidden_layers):
            specs = [a.layers[li] for a in archs]
            windows = tuple(
                s.window if c else None for s, c in zip(specs, routing.counts, strict=True)
            )
            if windows not in windowed:
                windowed[windows] = self._window_mask(
                    mask, causal, windows, position_ids, expert_ids, cache
                )
            layer_mask, layer_causal = windowed[windows]
            rope = [
                t[s.rope] if c and s.rope is not None else None
                for t, s, c in zip(tables, specs, routing.counts, strict=True)
            ]
            hidden = joint_layer(
                archs,
                [e.layers[li] for e in self.experts],
                hidden,
                rope,
                routing,
                bsz,
                seq,
                layer_mask,
                layer_idx=li,
                cache=cache,
                write_cache=write,
                dropout=dropout,
                causal=layer_causal,
            )
        if write:
            cache.commit(position_ids, expert_ids, valid, block_ids, segment_ids)

        hidden = [e.final_norm(h) for e, h in zip(self.experts, hidden, strict=True)]
        logits = [
            e.logits(h) if return_logits else h.new_zeros(0, e.vocab_size)
            for e, h in zip(self.experts, hidden, strict=True)
        ]
        out = SAMoEOutput(logits, hidden, routing.index, shape=(bsz, seq))
        if labels is not None:
            out.loss = self.loss(out, labels)
        return out

    @staticmethod
    def _insert_embeds(
        h: torch.Tensor, e: int, where: torch.Tensor, embeds: dict[int, torch.Tensor] | None
    ) -> torch.Tensor:
        m = int(where.sum())
        if m == 0:
            return h
        vec = (embeds or {}).get(e)
        if vec is None or vec.shape != (m, h.shape[1]):
            got = None if vec is None else tuple(vec.shape)
            raise ValueError(
                f"embeds[{e}] must be [{m}, {h.shape[1]}] (one vector per embed_mask position "
                f"routed to expert {e}, in row-major order), got {got}"
            )
        if not torch.isfinite(vec).all():
            raise ValueError(f"embeds[{e}] contains NaN or inf; check the encoder/adapter output")
        return h.masked_scatter(where[:, None], vec.to(h.dtype))

    @staticmethod
    def _mask(
        valid: torch.Tensor, attn_mask: torch.Tensor | None, cache: UnifiedKVCache | None
    ) -> torch.Tensor | None:
        """bool [B, 1, T, len(cache) + T] (True = attend), or None for plain causal attention."""
        bsz, seq = valid.shape
        cached = cache is not None and len(cache) > 0
        if attn_mask is None and bool(valid.all()):
            if not cached:
                return None
            if seq == 1 and bool(cache.meta.valid.all()):  # one new token sees every row
                return None
        causal = torch.ones(seq, seq, dtype=torch.bool, device=valid.device).tril()
        new = causal[None] & valid[:, None, :]
        if attn_mask is not None:
            new = new & attn_mask.bool()
        # a padding query attends to itself only, so its softmax row stays finite
        new = new | torch.eye(seq, dtype=torch.bool, device=valid.device)[None] & ~valid[:, :, None]
        if cached:
            old = cache.meta.valid[:, None, :].expand(bsz, seq, len(cache))
            new = torch.cat([old, new], 2)
        return new[:, None]

    @staticmethod
    def _window_mask(
        mask: torch.Tensor | None,
        causal: bool,
        windows: tuple[int | None, ...],
        positions: torch.Tensor,
        expert_ids: torch.Tensor,
        cache: UnifiedKVCache | None,
    ) -> tuple[torch.Tensor | None, bool]:
        """(mask, causal) of a layer where expert e's queries see only keys within windows[e]
        positions (``q - p < window``, as HF's sliding windows); unchanged when no window can
        hide a key of this forward."""
        sizes = [w for w in windows if w is not None]
        if not sizes:
            return mask, causal
        keys = (
            positions
            if cache is None or len(cache) == 0
            else torch.cat([cache.meta.position, positions], 1)
        )
        if int(positions.max() - keys.min()) < min(sizes):
            return mask, causal
        big = torch.iinfo(torch.long).max
        limit = positions.new_tensor([big if w is None else w for w in windows])[expert_ids]
        near = (positions[:, :, None] - keys[:, None, :]) < limit[:, :, None]  # [B, T, K]
        if mask is None:
            seq, k = positions.shape[1], keys.shape[1]
            base = torch.ones(seq, k, dtype=torch.bool, device=positions.device)
            mask = (base.tril(k - seq) if causal else base)[None, None]
        return mask & near[:, None], False

    # ---- training -----------------------------------------------------------------------------
    def loss(self, out: SAMoEOutput, labels: torch.Tensor) -> torch.Tensor:
        """Cross-entropy of every expert on the positions it predicts, averaged over all valid
        targets. labels: [B, T] aligned with the logits, -100 = ignore."""
        flat = labels.reshape(-1)
        total = flat.new_zeros((), dtype=torch.float32)
        count = 0
        for e, (expert, idx) in enumerate(zip(self.experts, out.index, strict=True)):
            lab = flat.index_select(0, idx)
            keep = lab != IGNORE_INDEX
            n = int(keep.sum())
            if n == 0:
                continue
            bad = lab[keep]
            if bad.min() < 0 or bad.max() >= expert.vocab_size:
                raise ValueError(
                    f"labels for expert {expert.name!r} outside its vocabulary "
                    f"[0, {expert.vocab_size}): {bad[(bad < 0) | (bad >= expert.vocab_size)][:5].tolist()}"
                )
            logits = out.logits[e]
            logits = (
                logits[keep]
                if logits.shape[0] == idx.numel()
                else expert.logits(out.hidden_states[e][keep])
            )
            total = total + F.cross_entropy(logits.float(), lab[keep], reduction="sum")
            count += n
        return total / max(count, 1)
