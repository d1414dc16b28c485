"""What every image tokenizer plugin provides, and where its ids go in an expert's vocabulary.

An image tokenizer maps uint8 RGB images [B, H, W, 3] to a grid of codebook ids [B, h, w] with
``h = H / spatial_factor`` and back. ``ImageVocabMapping`` places the codebook at a contiguous
offset of the expert's vocabulary, as Emu3 does with its ``<|visual token XXXXXX|>`` entries.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from sa_moe.errors import SaMoeError


class ImageTokenizerError(SaMoeError, ValueError):
    """Bad images or ids for an image tokenizer, or a mapping that does not fit."""


@runtime_checkable
class ImageTokenizer(Protocol):
    """The image tokenizer plugin interface."""

    codebook_size: int
    spatial_factor: int

    def encode(self, images: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Uint8 images [B, H, W, 3] -> LongTensor ids [B, H/f, W/f] in [0, codebook_size)."""
        ...

    def decode(self, ids: torch.Tensor) -> np.ndarray:
        """Ids [B, h, w] -> uint8 images [B, h*f, w*f, 3]."""
        ...

    def tokens_per_image(self, height: int, width: int) -> int:
        """Number of ids for one H x W image: (H/f) * (W/f)."""
        ...


def grid_shape(height: int, width: int, factor: int, *, who: str) -> tuple[int, int]:
    """(h, w) of the id grid; raises unless H and W are multiples of the spatial factor."""
    if height <= 0 or width <= 0 or height % factor or width % factor:
        raise ImageTokenizerError(
            f"{who}: image size {height}x{width} is not a positive multiple of the spatial "
            f"factor {factor}; resize or crop to e.g. {max(factor, height // factor * factor)}x"
            f"{max(factor, width // factor * factor)}"
        )
    return height // factor, width // factor


def as_uint8_images(images: Any, factor: int, *, who: str) -> torch.Tensor:
    """Validate images [B, H, W, 3] (or one [H, W, 3]) -> uint8 tensor [B, H, W, 3]."""
    t = torch.as_tensor(np.asarray(images) if not isinstance(images, torch.Tensor) else images)
    if t.ndim == 3:
        t = t.unsqueeze(0)
    if t.ndim != 4 or t.shape[-1] != 3:
        raise ImageTokenizerError(
            f"{who}: expected uint8 images [B, H, W, 3] (channels last), got shape {tuple(t.shape)}"
        )
    if t.dtype != torch.uint8:
        raise ImageTokenizerError(
            f"{who}: expected dtype uint8 (0..255), got {t.dtype}; convert with "
            "(x * 255).round().astype(np.uint8) if your frames are floats in [0, 1]"
        )
    grid_shape(int(t.shape[1]), int(t.shape[2]), factor, who=who)
    return t


def check_ids(ids: Any, codebook_size: int, *, who: str) -> torch.Tensor:
    """Validate ids [B, h, w] (or one [h, w]) -> LongTensor [B, h, w] in [0, codebook_size)."""
    t = torch.as_tensor(ids)
    if t.ndim == 2:
        t = t.unsqueeze(0)
    if t.ndim != 3 or t.dtype.is_floating_point or t.dtype == torch.bool:
        raise ImageTokenizerError(
            f"{who}: expected integer ids [B, h, w], got {tuple(t.shape)} of {t.dtype}"
        )
    t = t.long()
    if t.numel() and (t.min() < 0 or t.max() >= codebook_size):
        bad = t[(t < 0) | (t >= codebook_size)][0].item()
        raise ImageTokenizerError(
            f"{who}: id {bad} is outside the codebook [0, {codebook_size}); map expert ids back "
            "with ImageVocabMapping.to_image first"
        )
    return t


_EMU3_VISUAL = re.compile(r"^<\|visual token (\d{6})\|>$")


@dataclass(frozen=True)
class ImageVocabMapping:
    """Codebook id ``i`` <-> expert id ``offset + i`` (a contiguous block of codebook_size ids)."""

    offset: int
    codebook_size: int
    expert_vocab_size: int | None = None

    def __post_init__(self) -> None:
        if self.offset < 0 or self.codebook_size <= 0:
            raise ImageTokenizerError(
                f"ImageVocabMapping: need offset >= 0 and codebook_size > 0, got {self.offset}, "
                f"{self.codebook_size}"
            )
        if self.expert_vocab_size is not None and self.stop > self.expert_vocab_size:
            raise ImageTokenizerError(
                f"ImageVocabMapping: image ids [{self.offset}, {self.stop}) exceed the expert's "
                f"vocabulary of {self.expert_vocab_size}; lower the offset or grow the vocabulary"
            )

    @property
    def stop(self) -> int:
        """One past the last expert id of the block."""
        return self.offset + self.codebook_size

    @property
    def allowed_ids(self) -> torch.Tensor:
        """Expert ids [codebook_size] that stand for image tokens."""
        return torch.arange(self.offset, self.stop)

    @classmethod
    def from_emu3_vocab(cls, vocab: dict[str, int]) -> ImageVocabMapping:
        """Find Emu3's ``<|visual token NNNNNN|>`` entries in a tokenizer vocab; they must be one
        contiguous, ordered block."""
        pairs = sorted(
            (int(m.group(1)), idx) for tok, idx in vocab.items() if (m := _EMU3_VISUAL.match(tok))
        )
        if not pairs:
            raise ImageTokenizerError(
                "ImageVocabMapping.from_emu3_vocab: no '<|visual token NNNNNN|>' entries; is this "
                "an Emu3 tokenizer? Otherwise build ImageVocabMapping(offset, codebook_size)"
            )
        offset = pairs[0][1]
        for code, idx in pairs:
            if idx != offset + code:
                raise ImageTokenizerError(
                    f"ImageVocabMapping.from_emu3_vocab: visual token {code} has id {idx}, not "
                    f"{offset + code}; the visual tokens are not one contiguous block"
                )
        return cls(offset, len(pairs), len(vocab))

    def to_expert(self, ids: torch.Tensor) -> torch.Tensor:
        """Codebook ids (any shape) -> expert ids."""
        t = torch.as_tensor(ids).long()
        if t.numel() and (t.min() < 0 or t.max() >= self.codebook_size):
            bad = t[(t < 0) | (t >= self.codebook_size)][0].item()
            raise ImageTokenizerError(
                f"ImageVocabMapping.to_expert: codebook id {bad} is outside "
                f"[0, {self.codebook_size})"
            )
        return t + self.offset

    def to_image(self, expert_ids: torch.Tensor) -> torch.Tensor:
        """Expert ids (any shape) -> codebook ids; raises on any id outside the image block."""
        t = torch.as_tensor(expert_ids).long()
        if t.numel() and (t.min() < self.offset or t.max() >= self.stop):
            bad = t[(t < self.offset) | (t >= self.stop)][0].item()
            raise ImageTokenizerError(
                f"ImageVocabMapping.to_image: expert id {bad} is not an image token (those are "
                f"[{self.offset}, {self.stop})); strip <boi>/<eoi> first"
            )
        return t - self.offset
