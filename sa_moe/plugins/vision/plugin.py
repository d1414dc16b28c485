"""Registers the vision modality's image tokenizers with ``sa_moe.registry``."""

from __future__ import annotations

from sa_moe.registry import hookimpl


@hookimpl
def sa_moe_register_tokenizers(register) -> None:
    """``emu3_vq`` (transformers' Emu3VQVAE), ``vqvae`` (our small VQ-VAE) and ``default_vqvae``
    (the shipped one trained on TabletopEnv frames)."""
    register(
        "emu3_vq",
        "sa_moe.plugins.vision.emu3:Emu3ImageTokenizer",
        modality="vision",
        description="Emu3's VQ-VAE (transformers Emu3VQVAE), spatial factor 8",
    )
    register(
        "vqvae",
        "sa_moe.plugins.vision.vqvae:VQImageTokenizer",
        modality="vision",
        description="small VQ-VAE trainable on CPU (python -m sa_moe.plugins.vision.train_vqvae)",
    )
    register(
        "default_vqvae",
        "sa_moe.plugins.vision.vqvae:VQImageTokenizer.default",
        modality="vision",
        description="shipped VQ-VAE (codebook 256, 64 px -> 8x8) trained on TabletopEnv frames",
    )


@hookimpl
def sa_moe_register_modalities(register) -> None:
    """``image``: camera frames -> VQ ids in the vision expert's vocabulary."""
    register(
        "image",
        "sa_moe.plugins.vision.modality:ImageModality",
        description="image in: camera frames -> VQ ids, <|image_start|>..<|image_end|>",
    )
