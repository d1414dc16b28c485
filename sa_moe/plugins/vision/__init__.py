"""Vision modality: image tokenizers (Emu3's VQ-VAE, our small VQ-VAE) and their id mapping."""

from sa_moe.plugins.vision.base import ImageTokenizer, ImageTokenizerError, ImageVocabMapping
from sa_moe.plugins.vision.emu3 import Emu3ImageTokenizer
from sa_moe.plugins.vision.vqvae import VQImageTokenizer, VQVAEConfig

__all__ = [
    "Emu3ImageTokenizer",
    "ImageTokenizer",
    "ImageTokenizerError",
    "ImageVocabMapping",
    "VQImageTokenizer",
    "VQVAEConfig",
]
