"""No silent acceptance: a family without an adapter, and any config flag an adapter does not
implement, is refused by name, pointing to the adapter docs."""

from __future__ import annotations

import pytest
import torch
from transformers import AutoConfig, AutoModelForCausalLM

from sa_moe.architectures import (
    Architecture,
    UnsupportedArchitectureError,
    UnsupportedConfigError,
    architecture_for,
)
from sa_moe.errors import SaMoeError
from sa_moe.model import Expert, UnsupportedExpertError

from .families import GEOM, IDS, tiny_config

DOCS = r"docs/plugins\.md#architecture-adapters"


def test_the_errors_are_one_family():
    for cls in (UnsupportedArchitectureError, UnsupportedConfigError):
        assert issubclass(cls, UnsupportedExpertError)
        assert issubclass(cls, SaMoeError) and issubclass(cls, TypeError)


def test_a_family_without_adapter_is_refused_before_loading(tmp_path):
    cfg = AutoConfig.for_model(
        "gpt_neox",
        vocab_size=64,
        hidden_size=64,
        num_hidden_layers=2,
        num_attention_heads=4,
        intermediate_size=96,
    )
    AutoModelForCausalLM.from_config(cfg).save_pretrained(tmp_path / "neox")
    with pytest.raises(UnsupportedArchitectureError, match=rf"'speech'.*'gpt_neox'.*{DOCS}"):
        Expert.from_pretrained("speech", tmp_path / "neox")


@pytest.mark.parametrize(
    ("family", "overrides", "named"),
    [
        (
            "llama",
            dict(rope_parameters={"rope_type": "dynamic", "rope_theta": 1e4, "factor": 2.0}),
            "rope type 'dynamic'",
        ),
        (
            "qwen2",
            dict(
                rope_parameters={
                    "rope_type": "linear",
                    "rope_theta": 1e4,
                    "factor": 2.0,
                    "mrope_section": [2, 3, 3],
                }
            ),
            "mrope_section",
        ),
        (
            "llama",
            dict(
                rope_parameters={
                    "rope_type": "default",
                    "rope_theta": 1e4,
                    "partial_rotary_factor": 0.5,
                }
            ),
            "partial_rotary_factor",
        ),
        ("llama", dict(logits_scaling=4.0), "logits_scaling=4.0"),
        ("llama", dict(sliding_window=16), "sliding_window=16"),
        ("qwen2", dict(layer_types=["full_attention", "chunked_attention"]), "chunked_attention"),
        ("gemma3", dict(attn_logit_softcapping=30.0), "attn_logit_softcapping=30.0"),
        ("gemma3", dict(use_bidirectional_attention=True), "use_bidirectional_attention"),
        ("olmo2", dict(embedding_multiplier=2.0), "embedding_multiplier=2.0"),
    ],
)
def test_unimplemented_flags_are_refused_by_name(family, overrides, named):
    cfg = tiny_config(family, **overrides)
    with pytest.raises(UnsupportedConfigError, match=rf"{named}.*{DOCS}") as info:
        architecture_for(cfg)
    assert repr(cfg.model_type) in str(info.value)
    with pytest.raises(UnsupportedConfigError, match=named):
        Expert.from_config("x", cfg)


def test_phi3_longrope_is_refused():
    cfg = tiny_config(
        "phi3",
        rope_parameters={
            "rope_type": "longrope",
            "rope_theta": 1e4,
            "partial_rotary_factor": 1.0,
            "short_factor": [1.0] * 8,
            "long_factor": [2.0] * 8,
            "original_max_position_embeddings": 64,
        },
    )
    with pytest.raises(UnsupportedConfigError, match="rope type 'longrope'"):
        architecture_for(cfg)


def test_granite_is_never_run_as_llama():
    """The Llama adapter handed a Granite config refuses its multipliers instead of ignoring
    them (what accepted Granite before, 4.7e-3 to 0.39 off)."""
    with pytest.raises(UnsupportedConfigError, match="multiplier"):
        Architecture(tiny_config("granite"))


def test_a_refusal_names_the_expert_when_wrapping_a_model():
    from transformers import GPT2Config, GPT2LMHeadModel

    with pytest.raises(UnsupportedArchitectureError, match=rf"expert 'x'.*'gpt2'.*{DOCS}"):
        Expert("x", GPT2LMHeadModel(GPT2Config(n_layer=1, n_embd=32, n_head=2)))


def test_a_layer_without_the_adapters_modules_is_refused():
    cfg = AutoConfig.for_model(
        "llama", vocab_size=64, hidden_size=64, intermediate_size=96, **GEOM, **IDS
    )
    model = AutoModelForCausalLM.from_config(cfg)
    del model.model.layers[1].post_attention_layernorm
    with pytest.raises(UnsupportedExpertError, match="layer 1 has no `post_attention_layernorm`"):
        Expert("x", model)
    torch.manual_seed(0)
