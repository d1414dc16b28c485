"""Action modality: the FAST tokenizer, quantile normalisation and the FAST id mapping."""

from sa_moe.plugins.action.fast import (
    FastActionTokenizer,
    FastDecodeError,
    FastDecodeResult,
    FastTokenizerError,
    action_chunks,
)
from sa_moe.plugins.action.normalize import NormalizerError, QuantileNormalizer
from sa_moe.plugins.action.vocab import FastVocabMapping, VocabMappingError

__all__ = [
    "FastActionTokenizer",
    "FastDecodeError",
    "FastDecodeResult",
    "FastTokenizerError",
    "FastVocabMapping",
    "NormalizerError",
    "QuantileNormalizer",
    "VocabMappingError",
    "action_chunks",
]
