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
