"""The SA-MoE core: pure torch + transformers; knows nothing of speech or robots."""

from .cache import RowMeta, UnifiedKVCache
from .decoding import DecodeResult, decode
from .expert import Expert, Geometry, UnsupportedExpertError
from .lora import apply_lora, parameter_groups, set_trainable
from .model import IGNORE_INDEX, ExpertGeometryError, SAMoE, SAMoEOutput

__all__ = [
    "IGNORE_INDEX",
    "DecodeResult",
    "Expert",
    "ExpertGeometryError",
    "Geometry",
    "RowMeta",
    "SAMoE",
    "SAMoEOutput",
    "UnifiedKVCache",
    "UnsupportedExpertError",
    "apply_lora",
    "decode",
    "parameter_groups",
    "set_trainable",
]
