"""Registers the action modality's tokenizer and helpers with ``sa_moe.registry``."""

from __future__ import annotations

from sa_moe.registry import hookimpl


@hookimpl
def sa_moe_register_tokenizers(register) -> None:
    """FAST action tokenizer (``FastActionTokenizer.fit`` / ``.from_pretrained(dir)``)."""
    register(
        "fast",
        "sa_moe.plugins.action.fast:FastActionTokenizer",
        modality="action",
        description="FAST: DCT + BPE action tokenizer (scipy.fft + tokenizers)",
    )
    register(
        "fast_vocab_mapping",
        "sa_moe.plugins.action.vocab:FastVocabMapping.from_config",
        modality="action",
        description="FAST ids -> expert ids: last_id_minus | below | last_k",
    )
    register(
        "quantile_normalizer",
        "sa_moe.plugins.action.normalize:QuantileNormalizer",
        modality="action",
        description="q01/q99 normalisation of actions to [-1, 1] and back",
    )
