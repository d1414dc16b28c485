"""The image modality: camera frames in, VQ token ids out (in the vision expert's vocabulary).

Pipeline: ``vq`` (uint8 [B, H, W, 3] -> codebook ids [B, h * w], the image tokenizer) ->
``vocab`` (codebook id i -> expert id ``offset + i``; Emu3's visual-token block when the offset is
null). Each image segment reads one camera; the env names the observation key of each camera role
(``Env.camera_keys``: ``{"front": "agentview_image", "wrist": "robot0_eye_in_hand_image"}``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sa_moe.errors import StreamError
from sa_moe.modality import BindContext, Modality, ModalityError, Pipeline, Step, StreamSource
from sa_moe.modality.base import Frozen, fingerprint
from sa_moe.plugins.vision.base import ImageVocabMapping
from sa_moe.sequence.layout import Segment
from sa_moe.sequence.modality import IMAGE

#: LIBERO's camera keys; an env overrides them through its ``cameras``
DEFAULT_CAMERAS: dict[str, str] = {
    "front": "agentview_image",
    "wrist": "robot0_eye_in_hand_image",
}


class ImageModality(Modality):
    """Camera frames -> VQ ids per image segment.

    tokenizer: an image tokenizer (``encode(uint8 [B, H, W, 3]) -> ids [B, h, w]``,
    ``codebook_size``); cameras: segment name -> camera role (``{"image_front": "front"}``), or
    None for a segment with no live stream (speech-only mode's question image, given by a task);
    offset: expert id of codebook id 0 (None = Emu3's visual tokens in the vision expert's
    tokenizer).
    """

    spec = IMAGE

    def __init__(
        self,
        tokenizer: Any,
        cameras: Mapping[str, str | None] | None = None,
        offset: int | None = None,
    ) -> None:
        if tokenizer is None:
            raise ModalityError("image modality: no tokenizer; set modalities.image.tokenizer")
        self.tokenizer = tokenizer
        self.roles = dict(
            cameras if cameras is not None else {"image_front": "front", "image_wrist": "wrist"}
        )
        self.offset = offset
        self.keys = dict(DEFAULT_CAMERAS)
        self.maps: dict[str, ImageVocabMapping] = {}

    def bind(self, ctx: BindContext) -> None:
        super().bind(ctx)
        for seg in ctx.segments:
            expert = ctx.experts[seg.expert]
            if self.offset is None:
                if expert.tokenizer is None:
                    raise ModalityError(
                        "vocab.image_offset is null but the vision expert has no tokenizer to "
                        "find Emu3's visual tokens in; set vocab.image_offset"
                    )
                self.maps[seg.name] = ImageVocabMapping.from_emu3_vocab(
                    expert.tokenizer.get_vocab()
                )
            else:
                # the vocabulary bounds are checked with every other range by attach_vocabulary
                self.maps[seg.name] = ImageVocabMapping(
                    int(self.offset), int(self.tokenizer.codebook_size)
                )
            self._role(seg)  # fail now for a segment without a camera

    def bind_env(self, env: Any) -> None:
        self.keys = dict(env.camera_keys)

    def id_ranges(self) -> dict[str, list[tuple[int, int, str]]]:
        out: dict[str, list[tuple[int, int, str]]] = {}
        for seg in self.ctx.segments:
            m = self.maps[seg.name]
            out.setdefault(seg.expert, []).append((m.offset, m.stop - 1, "image"))
        return out

    @property
    def pipeline(self) -> Pipeline:
        steps = [Step("vq", self.tokenizer.encode, None, type(self.tokenizer).__name__)]
        if self.maps:
            m = next(iter(self.maps.values()))
            steps.append(Step("vocab", m.to_expert, m.to_image, f"expert id = {m.offset} + code"))
        return Pipeline(tuple(steps))

    def _role(self, seg: Segment) -> str | None:
        if seg.name not in self.roles:
            raise ModalityError(
                f"image segment {seg.name!r} names no camera (modalities.image.cameras has "
                f"{sorted(self.roles)}); set modalities.image.cameras.{seg.name}=front|wrist "
                "(or null: no live stream)"
            )
        return self.roles[seg.name]

    def source(self, segment: Segment) -> StreamSource | None:
        role = self._role(segment)
        if role is None:
            return None
        if role not in self.keys:
            raise StreamError(
                f"image segment {segment.name!r} reads camera {role!r}, which the env does not "
                f"have (cameras: {self.keys}); set modalities.image.cameras.{segment.name}"
            )
        return StreamSource(self.keys[role])

    def recorded_source(self, segment: Segment, cameras: Mapping[str, str]) -> StreamSource | None:
        """The episode's key of the segment's camera role (``cameras[role]``), else ``source``."""
        role = self._role(segment)
        if role is None:
            return None
        if role in cameras:
            return StreamSource(cameras[role])
        return self.source(segment)

    def encode(self, segment: Segment, raw: Any, *, block: int) -> list[list[int]]:
        img = np.asarray(raw)
        if img.ndim != 4 or img.shape[-1] != 3:
            raise StreamError(
                f"block {block}: {segment.name!r} frames must be uint8 [B, H, W, 3], got shape "
                f"{tuple(img.shape)}"
            )
        ids = self.tokenizer.encode(img).reshape(img.shape[0], -1)
        return self.maps[segment.name].to_expert(ids).tolist()

    # ---- the tokenized cache --------------------------------------------------------------
    def cache_fingerprint(self, segment: Segment) -> dict[str, str]:
        tok = self.tokenizer
        model = getattr(tok, "model", None)
        config = getattr(model, "config", None)
        config = vars(config) if config is not None and hasattr(config, "__dict__") else config
        weights = model if model is not None else repr(tok)
        return {"image_tokenizer": fingerprint(type(tok).__name__, repr(config), weights)}

    def frozen(self, segment: Segment, raws: Sequence[Any]) -> list[Frozen] | None:
        """Frames ``[H, W, 3]`` -> ``{"codes": int64 [h * w]}`` codebook ids each, one frame per
        tokenizer call (as the live session encodes them)."""
        out = []
        for k, raw in enumerate(raws):
            img = np.asarray(raw)
            if img.ndim != 3 or img.shape[-1] != 3:
                raise StreamError(
                    f"block {k}: {segment.name!r} frame must be uint8 [H, W, 3], got shape "
                    f"{tuple(img.shape)}"
                )
            codes = np.asarray(self.tokenizer.encode(img[None]), dtype=np.int64).reshape(-1)
            out.append({"codes": codes})
        return out

    def from_frozen(self, segment: Segment, parts: Frozen, *, block: int) -> list[int]:
        """Codebook ids -> expert ids (``offset + code``)."""
        return self.maps[segment.name].to_expert(parts["codes"]).tolist()
