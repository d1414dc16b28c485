"""The first-party architecture adapters, registered by HF ``model_type`` through the same hook a
third party uses (``sa_moe_register_architectures``). Targets are lazy: listing plugins imports no
model code."""

from __future__ import annotations

from sa_moe.registry import hookimpl

#: model_type -> "module:attr" of its adapter (every family here is tested against HF in fp32)
ADAPTERS: dict[str, str] = {
    "llama": "sa_moe.architectures.base:Llama",
    "mistral": "sa_moe.architectures.llama:Mistral",
    "qwen2": "sa_moe.architectures.llama:Qwen2",
    "qwen3": "sa_moe.architectures.llama:Qwen3",
    "emu3_text_model": "sa_moe.architectures.llama:Emu3Text",
    "smollm3": "sa_moe.architectures.llama:SmolLM3",
    "granite": "sa_moe.architectures.llama:Granite",
    "starcoder2": "sa_moe.architectures.llama:Starcoder2",
    "gemma": "sa_moe.architectures.gemma:Gemma",
    "gemma2": "sa_moe.architectures.gemma:Gemma2",
    "gemma3_text": "sa_moe.architectures.gemma:Gemma3Text",
    "phi3": "sa_moe.architectures.others:Phi3",
    "olmo2": "sa_moe.architectures.others:Olmo2",
    "cohere": "sa_moe.architectures.others:Cohere",
}


@hookimpl
def sa_moe_register_architectures(register):
    """Register every first-party adapter under its family's ``model_type``."""
    for model_type, target in ADAPTERS.items():
        register(model_type, target, description=f"HF {model_type} decoder, exact in fp32")
