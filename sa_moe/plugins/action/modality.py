"""The action modality: FAST ids out, decoded to robot actions through an explicit pipeline.

Pipeline, top-down on the way in (training targets, the dummy fill), bottom-up on the way out:
``binarize_gripper`` (out only: last dimension -> +-1), ``normalize`` (per-dimension q01/q99 ->
[-1, 1]), ``fast`` (DCT + BPE, FAST), ``vocab`` (FAST id f -> expert id ``last_id - f``, ELLSA's
placement below the pad id).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from sa_moe.modality import BindContext, Decoded, Modality, ModalityError, Pipeline, Step
from sa_moe.modality.base import ACTIONS, Frozen, StreamSource, fingerprint
from sa_moe.plugins.action.vocab import FastVocabMapping
from sa_moe.sequence.layout import Segment
from sa_moe.sequence.modality import ACTION


def binarize_gripper(actions: np.ndarray) -> np.ndarray:
    """[T, D] actions with the last dimension (the gripper) set to +1 (close) or -1 (open)."""
    out = np.array(actions, dtype=np.float64)
    out[:, -1] = np.where(out[:, -1] > 0, 1.0, -1.0)
    return out


class ActionModality(Modality):
    """Action out: FAST ids constrained to their block of the action expert's vocabulary.

    tokenizer: ``FastActionTokenizer`` (with its ``QuantileNormalizer``); last_id: expert id of
    FAST id 0 (None = the action expert's ``pad_token_id - 1``, as ELLSA); constrain: restrict
    generation to the FAST ids; action_dim: columns of a chunk (7 for LIBERO/CALVIN).
    """

    spec = ACTION

    def __init__(
        self,
        tokenizer: Any,
        last_id: int | None = None,
        constrain: bool = True,
        action_dim: int = 7,
    ) -> None:
        if tokenizer is None:
            raise ModalityError("action modality: no tokenizer; set modalities.action.tokenizer")
        self.tokenizer = tokenizer
        self.normalizer = getattr(tokenizer, "normalizer", None)
        self.last_id = last_id
        self.constrain = bool(constrain)
        self.action_dim = int(action_dim)
        self.maps: dict[str, FastVocabMapping] = {}
        self._fill: dict[str, list[int]] = {}

    # ---- binding ------------------------------------------------------------------------------
    def bind(self, ctx: BindContext) -> None:
        super().bind(ctx)
        for seg in ctx.segments:
            expert = ctx.experts[seg.expert]
            last = self.last_id
            if last is None:
                pad = expert.config.pad_token_id
                if pad is None:
                    raise ModalityError(
                        f"action modality: last_id is null and expert {expert.name!r} has no "
                        "pad_token_id; set vocab.fast_last_id (FAST id f goes to last_id - f)"
                    )
                last = int(pad) - 1
            self.maps[seg.name] = FastVocabMapping.last_id_minus(
                int(last), self.tokenizer.vocab_size, expert_vocab_size=expert.vocab_size
            )
            if seg.fill == "dummy_action":
                self._fill[seg.name] = self.encode_chunk(seg, _fill_chunk(seg))

    def id_ranges(self) -> dict[str, list[tuple[int, int, str]]]:
        out: dict[str, list[tuple[int, int, str]]] = {}
        for seg in self.ctx.segments:
            m = self.maps[seg.name]
            out.setdefault(seg.expert, []).append((m.first_id, m.last_id, "FAST"))
        return out

    def pipeline_for(self, segment: Segment) -> Pipeline:
        """The steps of ``segment``: encode runs them top-down, decode bottom-up (lenient FAST
        decoding; ``decode`` below runs the same steps and names every repair)."""
        tok, T, D = self.tokenizer, segment.budget, self.action_dim
        steps = [Step("binarize_gripper", None, binarize_gripper, "last dim -> +-1")]
        if self.normalizer is not None:
            n = self.normalizer
            steps.append(Step("normalize", n.normalize, n.unnormalize, "q01/q99 -> [-1, 1]"))
        steps.append(
            Step(
                "fast",
                lambda x: [int(i) for i in tok.encode(np.asarray(x, dtype=np.float64))],
                lambda ids: tok.decode([int(i) for i in ids], T, D, report=False),
                f"DCT + BPE, scale {getattr(tok, 'scale', '?')}, {tok.vocab_size} ids",
            )
        )
        if segment.name in self.maps:
            m = self.maps[segment.name]
            steps.append(
                Step(
                    "vocab",
                    lambda f: [int(i) for i in m.to_expert(list(f))],
                    lambda e: [int(i) for i in m.to_fast(list(e))],
                    f"expert id = {m.last_id} - FAST id",
                )
            )
        return Pipeline(tuple(steps))

    @property
    def pipeline(self) -> Pipeline:
        ctx = getattr(self, "ctx", None)
        return (
            self.pipeline_for(ctx.segments[0]) if ctx is not None and ctx.segments else Pipeline()
        )

    def encode_chunk(self, segment: Segment, chunk: np.ndarray) -> list[int]:
        """Raw actions [T, D] -> expert ids: the pipeline's encode (normalise, FAST, vocabulary)."""
        return list(self.pipeline_for(segment).encode(np.asarray(chunk, dtype=np.float64)))

    # ---- training targets -----------------------------------------------------------------
    def target_source(self, segment: Segment) -> StreamSource | None:
        """The episode's actions, one per control step (``ACTIONS``)."""
        return StreamSource(ACTIONS, series=True)

    def resample(self, segment: Segment, groups: Sequence[np.ndarray]) -> np.ndarray:
        """Control steps -> one label frame per group ``[len(groups), D]``: the mean of the
        steps' position/rotation deltas and the last step's gripper.

        Holding that mean for the group's steps (the runtime holds each action for
        ``steps_per_action`` control steps) moves the arm as far as the steps did; the gripper is
        a command, not a delta, so the latest one counts. An empty group (past the end of the
        recording) is a hold: no motion, the gripper as it was.
        """
        frames: list[np.ndarray] = []
        width = next((g.shape[1] for g in groups if len(g)), self.action_dim)
        gripper = -1.0  # LIBERO's open gripper, until a step says otherwise
        for g in groups:
            g = np.asarray(g, dtype=np.float64)
            if len(g):
                frame = g.mean(0)
                frame[-1] = g[-1, -1]
            else:
                frame = np.zeros(width, dtype=np.float64)
                frame[-1] = frames[-1][-1] if frames else gripper
            frames.append(frame)
        return np.stack(frames)

    def target(self, segment: Segment, raw: Any) -> list[int | str]:
        """One block's raw chunk ``[budget, D]`` -> expert ids (``encode_chunk``)."""
        return list(self.encode_chunk(segment, np.asarray(raw, dtype=np.float64)))

    def cache_fingerprint(self, segment: Segment) -> dict[str, str]:
        tok = self.tokenizer
        bpe = getattr(tok, "bpe", None)
        norm = self.normalizer.to_dict() if hasattr(self.normalizer, "to_dict") else None
        config = {
            k: getattr(tok, k, None)
            for k in ("scale", "min_token", "max_token", "time_horizon", "action_dim", "clip_range")
        }
        state = bpe.to_str() if bpe is not None else repr(tok)
        return {
            "fast": fingerprint(type(tok).__name__, state, config, norm),
            "frames": fingerprint(segment.budget, self.action_dim),
        }

    def frozen(self, segment: Segment, raws: Sequence[Any]) -> list[Frozen] | None:
        """Raw chunks ``[budget, D]`` -> ``{"fast": int64 FAST ids}`` each: the pipeline's
        ``normalize`` and ``fast`` steps (its ``vocab`` step is ``from_frozen``)."""
        out = []
        for raw in raws:
            x = np.asarray(raw, dtype=np.float64)
            if self.normalizer is not None:
                x = self.normalizer.normalize(x)
            ids = self.tokenizer.encode(np.asarray(x, dtype=np.float64))
            out.append({"fast": np.asarray([int(i) for i in ids], dtype=np.int64)})
        return out

    def from_frozen(self, segment: Segment, parts: Frozen, *, block: int) -> list[int]:
        """FAST ids -> expert ids (``last_id - f``)."""
        return [int(i) for i in self.maps[segment.name].to_expert(parts["fast"].tolist())]

    # ---- output -------------------------------------------------------------------------------
    def fill_ids(self, segment: Segment) -> list[int] | None:
        return self._fill.get(segment.name)

    def allowed_ids(self, segment: Segment) -> torch.Tensor | None:
        if not self.constrain:
            return None
        return torch.as_tensor(self.maps[segment.name].allowed_ids, dtype=torch.long)

    def decode(self, segment: Segment, ids: Sequence[int]) -> Decoded:
        """Expert ids -> raw actions [T, D] (binarised gripper); repairs are named."""
        m = self.maps[segment.name]
        out = Decoded([int(i) for i in ids])
        out.is_fill = not out.ids or out.ids == self._fill.get(segment.name)
        bad = [i for i in out.ids if i not in m]
        for i in bad[:3]:
            out.problems.append(
                f"action: id {i} outside FAST range [{m.first_id}, {m.last_id}] dropped"
            )
        if len(bad) > 3:
            out.problems.append(f"action: {len(bad) - 3} more id(s) outside the FAST range dropped")
        body = [i for i in out.ids if i in m]
        if not body:
            out.problems.append("action: no FAST ids to decode")
            return out
        T = segment.budget
        if T is None:
            out.problems.append(
                f"action: segment {segment.name!r} has no frame budget to decode into"
            )
            return out
        fast = [int(i) for i in np.asarray(m.to_fast(np.asarray(body, dtype=np.int64))).reshape(-1)]
        out.value = fast
        try:
            res = self.tokenizer.try_decode(fast, T, self.action_dim, strict=True)
            actions = res.actions
            if actions is None:
                out.problems.append(f"action: malformed FAST ids ({res.reason}); decoded leniently")
                actions = self.tokenizer.decode(fast, T, self.action_dim, report=False)
        except Exception as exc:  # noqa: BLE001 - a bad chunk must not end the session
            out.problems.append(f"action: decode failed: {type(exc).__name__}: {exc}")
            return out
        actions = np.asarray(actions, dtype=np.float64)
        if self.normalizer is not None:
            actions = np.asarray(self.normalizer.unnormalize(actions), dtype=np.float64)
        out.actions = binarize_gripper(actions)
        return out


def _fill_chunk(segment: Segment) -> np.ndarray:
    if segment.fill_value is None or segment.budget is None:
        raise ModalityError(
            f"action modality: segment {segment.name!r} fills with the dummy action but has no "
            "fill_value or frame budget"
        )
    return np.tile(np.asarray(segment.fill_value, dtype=np.float64), (segment.budget, 1))
