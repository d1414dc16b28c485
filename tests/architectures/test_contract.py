"""The adapter kind's contract: registered by model_type, HF state-dict keys unchanged (pinned
for Llama, Qwen2 and Emu3: checkpoints and LoRA injection depend on them), logical LoRA targets,
and the blind spot of untouched norms closed (a misplaced norm fails the equivalence tests)."""

from __future__ import annotations

import torch

from sa_moe.architectures import Architecture, architecture_for
from sa_moe.architectures.plugin import ADAPTERS
from sa_moe.model import Expert, SAMoE
from sa_moe.registry import available

from .families import FAMILIES, tiny_config

LAYER = "hf_model.model.layers.{i}."
#: the state-dict keys of one decoder layer, as HF names them (tiny configs of families.py)
PINNED = {
    "llama": [
        *(f"self_attn.{p}_proj.{w}" for p in "qkvo" for w in ("weight", "bias")),
        *(f"mlp.{p}_proj.{w}" for p in ("gate", "up", "down") for w in ("weight", "bias")),
        "input_layernorm.weight",
        "post_attention_layernorm.weight",
    ],
    "qwen2": [
        *(f"self_attn.{p}_proj.{w}" for p in "qkv" for w in ("weight", "bias")),
        "self_attn.o_proj.weight",
        *(f"mlp.{p}_proj.weight" for p in ("gate", "up", "down")),
        "input_layernorm.weight",
        "post_attention_layernorm.weight",
    ],
    "emu3": [
        *(f"self_attn.{p}_proj.weight" for p in "qkvo"),
        *(f"mlp.{p}_proj.weight" for p in ("gate", "up", "down")),
        "input_layernorm.weight",
        "post_attention_layernorm.weight",
    ],
}
TOP = [
    "hf_model.model.embed_tokens.weight",
    "hf_model.model.norm.weight",
    "hf_model.lm_head.weight",
]


def test_every_first_party_family_is_registered():
    assert set(ADAPTERS) <= set(available("architecture"))
    assert {FAMILIES[f][0] for f in FAMILIES} == set(ADAPTERS)
    for family in FAMILIES:
        cfg = tiny_config(family)
        assert architecture_for(cfg).family == cfg.model_type


def test_state_dict_keys_are_pinned_hf_names():
    for family, layer in PINNED.items():
        ex = Expert.from_config(family, tiny_config(family), seed=0)
        keys = list(ex.state_dict())
        want = [LAYER.format(i=i) + k for i in range(2) for k in layer] + TOP
        assert sorted(keys) == sorted(want), family
        assert keys == ["hf_model." + k for k in ex.hf_model.state_dict()]


def test_logical_lora_targets_map_to_each_familys_modules():
    def targets(family, logical):
        return Expert.from_config(family, tiny_config(family)).lora_target_modules(logical)

    assert targets("llama", ["q", "k", "v"]) == ["q_proj", "k_proj", "v_proj"]
    assert targets("phi3", ["q", "k", "v", "mlp"]) == ["qkv_proj", "gate_up_proj", "down_proj"]
    assert targets("starcoder2", ["o", "mlp"]) == ["o_proj", "c_fc", "c_proj"]
    assert targets("llama", ["q_proj", "o"]) == ["q_proj", "o_proj"]  # module names pass through


class _NormBeforeMlpIsInputNorm(Architecture):
    """The bug the issue describes: the MLP reads input_layernorm instead of the post-attention
    norm. With every norm weight at 1 (HF's init) it is invisible; perturbed, it is caught."""

    def post_attention(self, layer, h, a):
        h = h + layer.self_attn.o_proj(a)
        return h + layer.mlp(layer.input_layernorm(h))


def test_the_untouched_norm_blind_spot_is_closed(checkpoints):
    path = checkpoints.path("llama")
    good = Expert.from_pretrained("good", path)
    bad = Expert.from_pretrained("bad", path, architecture=_NormBeforeMlpIsInputNorm(good.config))
    ids = torch.randint(0, 80, (1, 11))
    with torch.no_grad():
        ref = good.hf_model(input_ids=ids).logits[0]
        assert (SAMoE([good])(ids, torch.zeros_like(ids)).logits[0] - ref).abs().max() < 1e-5
        assert (SAMoE([bad])(ids, torch.zeros_like(ids)).logits[0] - ref).abs().max() > 1e-3
    fresh = Expert.from_config("fresh", tiny_config("llama"), seed=0)  # norms at 1: blind
    bad_fresh = Expert("b", fresh.hf_model, architecture=_NormBeforeMlpIsInputNorm(fresh.config))
    with torch.no_grad():
        a = SAMoE([fresh])(ids, torch.zeros_like(ids)).logits[0]
        b = SAMoE([bad_fresh])(ids, torch.zeros_like(ids)).logits[0]
    assert (a - b).abs().max() < 1e-5  # why every equivalence test perturbs its norms
