"""Registers the text modality's tokenizers with ``sa_moe.registry``."""

from __future__ import annotations

from sa_moe.registry import hookimpl


@hookimpl
def sa_moe_register_tokenizers(register) -> None:
    """``hf_text`` (any local AutoTokenizer directory) and ``default_text`` (the embedded BPE)."""
    register(
        "hf_text",
        "sa_moe.plugins.text.tokenizer:TextTokenizer.from_pretrained",
        modality="text",
        description="any local Hugging Face tokenizer directory (AutoTokenizer)",
    )
    register(
        "default_text",
        "sa_moe.plugins.text.tokenizer:TextTokenizer.default",
        modality="text",
        description="byte-level BPE trained on the shipped corpus (sa_moe/assets/tokenizer)",
    )


@hookimpl
def sa_moe_register_modalities(register) -> None:
    """``text``: the model's words (and the system prompt's ids)."""
    register(
        "text",
        "sa_moe.plugins.text.modality:TextModality",
        description="text out: <= budget ids or <|silence|>, <|text_start|>..<|text_end|>",
    )
