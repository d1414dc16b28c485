"""Tiny HF configs of every first-party family, each with non-trivial settings (rope types,
multipliers, soft-caps, fused projections, NoPE layers, per-layer windows), and the perturbation
that moves every norm weight and bias away from its init (so each parameter's role is tested)."""

from __future__ import annotations

import torch
import transformers
from transformers import AutoConfig

#: the attention geometry every test expert shares (so any family mixes with the Llama expert)
GEOM = dict(num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2, head_dim=16)
IDS = dict(pad_token_id=0, bos_token_id=1, eos_token_id=2)

#: family -> (model_type, config overrides); vocab sizes differ on purpose (ids < 80 fit all)
FAMILIES: dict[str, tuple[str, dict]] = {
    "llama": (
        "llama",
        dict(
            vocab_size=97,
            hidden_size=64,
            attention_bias=True,
            mlp_bias=True,
            rope_parameters={
                "rope_type": "llama3",
                "rope_theta": 500000.0,
                "factor": 8.0,
                "low_freq_factor": 1.0,
                "high_freq_factor": 4.0,
                "original_max_position_embeddings": 16,
            },
        ),
    ),
    "qwen2": (
        "qwen2",
        dict(
            vocab_size=113,
            hidden_size=96,
            rope_parameters={"rope_type": "linear", "rope_theta": 1e6, "factor": 2.0},
        ),
    ),
    "qwen3": (
        "qwen3",
        dict(
            vocab_size=101,
            hidden_size=80,
            rope_parameters={
                "rope_type": "yarn",
                "rope_theta": 1e6,
                "factor": 4.0,
                "original_max_position_embeddings": 16,
            },
        ),
    ),
    "mistral": (
        "mistral",
        dict(vocab_size=89, hidden_size=64, sliding_window=None, rope_theta=12345.0),
    ),
    "gemma": (
        "gemma",
        dict(
            vocab_size=91,
            hidden_size=48,
            rope_parameters={"rope_type": "linear", "rope_theta": 10000.0, "factor": 3.0},
        ),
    ),
    "granite": (  # multipliers of a real checkpoint (granite-3.x 2B)
        "granite",
        dict(
            vocab_size=83,
            hidden_size=64,
            embedding_multiplier=12.0,
            residual_multiplier=0.22,
            attention_multiplier=0.0078125,
            logits_scaling=8.0,
            rope_parameters={"rope_type": "default", "rope_theta": 10000000.0},
        ),
    ),
    "gemma2": (
        "gemma2",
        dict(
            vocab_size=87,
            hidden_size=64,
            query_pre_attn_scalar=24,
            attn_logit_softcapping=0.5,  # small: tanh really bends the tiny model's logits
            final_logit_softcapping=1.5,
            sliding_window=5,
            layer_types=["sliding_attention", "full_attention"],
            rope_parameters={"rope_type": "default", "rope_theta": 20000.0},
        ),
    ),
    "gemma3": (
        "gemma3_text",
        dict(
            vocab_size=85,
            hidden_size=64,
            query_pre_attn_scalar=20,
            final_logit_softcapping=2.0,
            sliding_window=6,
            layer_types=["sliding_attention", "full_attention"],
            rope_parameters={
                "sliding_attention": {"rope_type": "default", "rope_theta": 10000.0},
                "full_attention": {"rope_type": "linear", "rope_theta": 1e6, "factor": 4.0},
            },
        ),
    ),
    "phi3": (
        "phi3",
        dict(
            vocab_size=95,
            hidden_size=64,
            pad_token_id=0,
            rope_parameters={
                "rope_type": "default",
                "rope_theta": 10000.0,
                "partial_rotary_factor": 0.5,
            },
        ),
    ),
    "olmo2": (
        "olmo2",
        dict(
            vocab_size=93,
            hidden_size=64,
            rope_parameters={"rope_type": "linear", "rope_theta": 500000.0, "factor": 2.0},
        ),
    ),
    "cohere": (
        "cohere",
        dict(
            vocab_size=99,
            hidden_size=64,
            use_qk_norm=True,
            logit_scale=0.5,
            rope_parameters={"rope_type": "default", "rope_theta": 8000.0},
        ),
    ),
    "emu3": (
        "emu3_text_model",
        dict(
            vocab_size=80,
            hidden_size=64,
            attention_dropout=0.1,  # the release's value: off in eval, as in HF
            rope_parameters={"rope_type": "default", "rope_theta": 1e6},
        ),
    ),
    "starcoder2": (
        "starcoder2",
        dict(
            vocab_size=81,
            hidden_size=64,
            use_bias=True,
            rope_parameters={"rope_type": "linear", "rope_theta": 100000.0, "factor": 2.0},
        ),
    ),
    "smollm3": (
        "smollm3",
        dict(
            vocab_size=97,
            hidden_size=64,
            no_rope_layers=[1, 0],  # layer 1 has no RoPE
            rope_parameters={"rope_type": "default", "rope_theta": 2000000.0},
        ),
    ),
}


def tiny_config(family: str, **overrides):
    """The tiny HF config of ``family`` (see FAMILIES), with ``overrides`` applied."""
    model_type, kw = FAMILIES[family]
    kw = {**GEOM, **IDS, "intermediate_size": 96, "max_position_embeddings": 512, **kw}
    kw.update(overrides)
    if model_type == "emu3_text_model":
        return transformers.Emu3TextConfig(**kw)
    return AutoConfig.for_model(model_type, **kw)


@torch.no_grad()
def perturb(model: torch.nn.Module, seed: int = 0) -> int:
    """Move every norm weight/bias and every bias away from its init (ones, zeros); returns how
    many tensors were moved."""
    g = torch.Generator().manual_seed(seed)
    moved = 0
    for name, p in model.named_parameters():
        if "norm" in name or name.endswith(".bias"):
            p.add_(0.3 * torch.randn(p.shape, generator=g))
            moved += 1
    return moved
