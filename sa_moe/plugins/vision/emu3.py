"""Emu3's VQ-VAE (what ELLSA/UniVLA tokenise images with) as an image tokenizer plugin.

Wraps ``transformers.Emu3VQVAE``: built from an ``Emu3VQVAEConfig`` (tiny, random init, for
tests) or loaded from a local ``save_pretrained`` directory. Spatial factor
``2 ** (len(channel_multiplier) - 1)`` (8 for Emu3): a 200x200 frame is a 25x25 grid, 625 ids.
Pixels are scaled to [0, 1] and normalised with the image mean/std (0.5/0.5, i.e. [-1, 1], unless
the directory's ``preprocessor_config.json`` says otherwise).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sa_moe.plugins.vision.base import (
    ImageTokenizerError,
    ImageVocabMapping,
    as_uint8_images,
    check_ids,
    grid_shape,
)

_VQ_PREFIXES = ("model.vqmodel.", "vqmodel.")


class Emu3ImageTokenizer:
    """``encode(uint8 [B, H, W, 3]) -> ids [B, H/8, W/8]``; ``decode(ids) -> uint8 images``."""

    def __init__(
        self,
        vqvae: Any,
        *,
        image_mean: Sequence[float] = (0.5, 0.5, 0.5),
        image_std: Sequence[float] = (0.5, 0.5, 0.5),
    ) -> None:
        self.vqvae = vqvae.eval()
        self.codebook_size = int(vqvae.config.codebook_size)
        self.spatial_factor = int(vqvae.spatial_scale_factor)
        self._mean = torch.tensor(image_mean, dtype=torch.float32).view(1, 3, 1, 1)
        self._std = torch.tensor(image_std, dtype=torch.float32).view(1, 3, 1, 1)
        # set by from_pretrained on a full Emu3 checkpoint: codebook ids <-> Emu3 text vocab ids
        self.vocab_mapping: ImageVocabMapping | None = None

    @classmethod
    def from_config(cls, config: Any = None, **config_kwargs: Any) -> Emu3ImageTokenizer:
        """Build with random weights from an ``Emu3VQVAEConfig`` (or its keyword arguments)."""
        from transformers import Emu3VQVAE, Emu3VQVAEConfig

        if config is None:
            config = Emu3VQVAEConfig(**config_kwargs)
        elif config_kwargs:
            raise ImageTokenizerError(
                "Emu3ImageTokenizer.from_config: pass either a config or keyword arguments"
            )
        return cls(Emu3VQVAE(config))

    @classmethod
    def from_pretrained(cls, directory: str | Path, **kwargs: Any) -> Emu3ImageTokenizer:
        """Load from a local directory (never from a hub).

        Either an ``Emu3VQVAE`` directory (model_type ``emu3_vqgan``) or a full Emu3 checkpoint
        (model_type ``emu3``), of which only the ``vqmodel`` weights are read; the latter also
        sets ``vocab_mapping`` from its ``vocabulary_map`` (the ``<|visual token N|>`` block).
        """
        from transformers import Emu3VQVAE

        d = Path(directory)
        if not (d / "config.json").is_file():
            raise ImageTokenizerError(
                f"Emu3ImageTokenizer.from_pretrained: {d} has no config.json; pass a local "
                "directory written by Emu3VQVAE.save_pretrained or an Emu3 checkpoint"
            )
        cfg = json.loads((d / "config.json").read_text())
        mapping = None
        if cfg.get("model_type") == "emu3":
            model = _vqvae_from_full_checkpoint(d, cfg)
            if cfg.get("vocabulary_map"):
                mapping = ImageVocabMapping.from_emu3_vocab(cfg["vocabulary_map"])
        else:
            model = Emu3VQVAE.from_pretrained(str(d), local_files_only=True, **kwargs)
        stats: dict[str, Any] = {}
        pre = d / "preprocessor_config.json"
        if pre.is_file():
            pcfg = json.loads(pre.read_text())
            stats = {k: pcfg[k] for k in ("image_mean", "image_std") if k in pcfg}
        tok = cls(model, **stats)
        tok.vocab_mapping = mapping
        return tok

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write the VQ-VAE weights/config and the mean/std used for pixels."""
        d = Path(directory)
        self.vqvae.save_pretrained(str(d))
        pre = {
            "image_mean": self._mean.flatten().tolist(),
            "image_std": self._std.flatten().tolist(),
        }
        (d / "preprocessor_config.json").write_text(json.dumps(pre, indent=2))
        return d

    def tokens_per_image(self, height: int, width: int) -> int:
        """(H / 8) * (W / 8) for Emu3; e.g. 200x200 -> 625."""
        h, w = grid_shape(height, width, self.spatial_factor, who="Emu3ImageTokenizer")
        return h * w

    @torch.no_grad()
    def encode(self, images: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Uint8 images [B, H, W, 3] -> LongTensor ids [B, H/f, W/f]."""
        x = as_uint8_images(images, self.spatial_factor, who="Emu3ImageTokenizer.encode")
        b, h, w, _ = x.shape
        pixels = x.permute(0, 3, 1, 2).float().div(255.0)
        pixels = (pixels - self._mean) / self._std
        sizes = torch.tensor([[h, w]] * b)
        out = self.vqvae.encode(pixels.to(self.vqvae.dtype), image_sizes=sizes)
        return torch.stack(list(out.image_tokens)).long()

    @torch.no_grad()
    def decode(self, ids: torch.Tensor) -> np.ndarray:
        """Ids [B, h, w] -> uint8 images [B, h*f, w*f, 3]."""
        t = check_ids(ids, self.codebook_size, who="Emu3ImageTokenizer.decode")
        pixels = self.vqvae.decode(t).float()
        pixels = (pixels * self._std + self._mean).clamp(0.0, 1.0)
        return (pixels * 255.0).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()


def _vqvae_from_full_checkpoint(d: Path, cfg: dict) -> Any:
    """Build Emu3VQVAE from a full Emu3 checkpoint's ``vq_config`` and its ``vqmodel.*`` tensors."""
    from safetensors import safe_open
    from transformers import Emu3VQVAE, Emu3VQVAEConfig

    index = d / "model.safetensors.index.json"
    if index.is_file():
        shards = sorted(set(json.loads(index.read_text())["weight_map"].values()))
    elif (d / "model.safetensors").is_file():
        shards = ["model.safetensors"]
    else:
        raise ImageTokenizerError(
            f"Emu3ImageTokenizer.from_pretrained: {d} is an Emu3 checkpoint without safetensors "
            "weights (model.safetensors or model.safetensors.index.json)"
        )
    state: dict[str, torch.Tensor] = {}
    for shard in shards:
        with safe_open(str(d / shard), framework="pt") as f:
            for key in f.keys():
                for prefix in _VQ_PREFIXES:
                    if key.startswith(prefix):
                        state[key[len(prefix) :]] = f.get_tensor(key)
                        break
    if not state:
        raise ImageTokenizerError(
            f"Emu3ImageTokenizer.from_pretrained: no tensors under {' or '.join(_VQ_PREFIXES)} in "
            f"{d}; is this an Emu3 checkpoint with its VQ-VAE?"
        )
    vq_cfg = dict(cfg.get("vq_config") or {})
    vq_cfg.pop("model_type", None)
    model = Emu3VQVAE(Emu3VQVAEConfig(**vq_cfg))
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ImageTokenizerError(
            f"Emu3ImageTokenizer.from_pretrained: the VQ-VAE weights in {d} do not match its "
            f"vq_config (missing {missing[:3]}, unexpected {unexpected[:3]})"
        )
    return model.eval()
