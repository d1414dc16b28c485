"""A family sa-moe does not ship (OLMo v1) is refused by name, then added by a plugin through
``sa_moe_register_architectures`` and exact against HF: the equivalence test to copy for a new
family (docs/plugins.md, "Architecture adapters")."""

from __future__ import annotations

import pytest
import torch
from transformers import AutoConfig, AutoModelForCausalLM

from sa_moe.architectures import UnsupportedArchitectureError
from sa_moe.model import Expert, SAMoE
from sa_moe.registry import get_plugin_manager

from . import olmo_adapter
from .families import GEOM, IDS, perturb
from .reference import every_expert_reference

ATOL = 1e-5


@pytest.fixture
def olmo_dir(tmp_path):
    cfg = AutoConfig.for_model(
        "olmo",
        vocab_size=90,
        hidden_size=64,
        intermediate_size=96,
        clip_qkv=0.6,  # small enough to clamp the tiny model's projections
        attention_bias=True,
        rope_parameters={"rope_type": "linear", "rope_theta": 10000.0, "factor": 2.0},
        **GEOM,
        **IDS,
    )
    torch.manual_seed(0)
    model = AutoModelForCausalLM.from_config(cfg)
    perturb(model)
    model.save_pretrained(tmp_path / "olmo")
    return tmp_path / "olmo"


@pytest.fixture
def olmo_plugin():
    manager = get_plugin_manager()
    manager.register_plugin(olmo_adapter, "olmo-adapter", package="my-olmo-adapter")
    yield
    manager.unregister_plugin("olmo-adapter")


def test_without_the_plugin_olmo_is_refused_by_name(olmo_dir):
    with pytest.raises(UnsupportedArchitectureError, match=r"'olmo'.*docs/plugins\.md"):
        Expert.from_pretrained("olmo", olmo_dir)


def test_the_plugin_adapter_is_exact(olmo_dir, olmo_plugin, tmp_path):
    ex = Expert.from_pretrained("olmo", olmo_dir)
    assert type(ex.architecture) is olmo_adapter.Olmo
    # 1. alone: equal to the HF model's logits
    ids = torch.randint(0, 80, (2, 17))
    with torch.no_grad():
        got = SAMoE([ex])(ids, torch.zeros_like(ids)).logits[0]
        ref = ex.hf_model(input_ids=ids).logits
    torch.testing.assert_close(got.view(2, 17, -1), ref, atol=ATOL, rtol=0)
    # 2. mixed with a first-party expert: equal to the every-expert reference
    llama = Expert.from_config(
        "llama",
        AutoConfig.for_model(
            "llama", vocab_size=97, hidden_size=48, intermediate_size=64, **GEOM, **IDS
        ),
        seed=1,
    )
    llama.save_pretrained(tmp_path / "llama")
    model = SAMoE([llama, ex])
    route = (torch.arange(17) // 3 % 2).expand(2, 17).clone()
    route[1] = 1 - route[1]
    with torch.no_grad():
        out = model(ids, route)
    hf = [
        AutoModelForCausalLM.from_pretrained(p, attn_implementation="eager").eval()
        for p in (tmp_path / "llama", olmo_dir)
    ]
    ref = every_expert_reference(hf, ids, route)
    for e in range(2):
        torch.testing.assert_close(out.logits[e], ref[e], atol=ATOL, rtol=0)
