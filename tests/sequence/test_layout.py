from dataclasses import replace
from pathlib import Path

import pytest
from omegaconf import OmegaConf
from transformers import LlamaConfig

from sa_moe.model import Expert
from sa_moe.sequence import (
    EXPERT_VARIANTS,
    PAPER_NAMES,
    LayoutError,
    SpecialTokenError,
    TimeBlockLayout,
    layout_048s,
    layout_1s,
    layout_preset,
)
from sa_moe.sequence import tokens as tk
from sa_moe.sequence.modality import PRESET_SPECS, ModalitySpec

from .conftest import DictVocab, attach_dict

CONF = Path(__file__).resolve().parents[2] / "sa_moe" / "conf" / "layout"


def summary(layout):
    return [
        (s.name, s.modality, s.io, s.budget, s.unit, s.history, s.fill) for s in layout.segments
    ]


def test_preset_1s_is_the_papers_block():
    lay = layout_1s()
    assert lay.block_seconds == 1.0 and lay.mode == "default"
    assert summary(lay) == [
        ("speech_in", "speech", "input", 5, "embeddings", None, "empty"),
        ("image_front", "image", "input", 625, "tokens", 2, "empty"),
        ("image_wrist", "image", "input", 625, "tokens", 2, "empty"),
        ("text_out", "text", "output", 8, "tokens", None, "silence"),
        ("action_out", "action", "output", 10, "frames", 2, "dummy_action"),
    ]
    assert lay.segment("action_out").fill_value == (0, 0, 0, 0, 0, 0, -1)
    assert lay.prompt is not None and lay.prompt.io == "input" and lay.prompt.history is None
    assert [s.name for s in lay.output_segments] == ["text_out", "action_out"]


def test_preset_048s_budgets():
    lay = layout_048s()
    assert lay.block_seconds == 0.48
    assert [s.budget for s in lay.segments] == [2, 625, 625, 4, 5]
    assert summary(lay)[1:3] == summary(layout_1s())[1:3]
    assert layout_preset("0.48s") == lay and layout_preset("1s") == layout_1s()
    with pytest.raises(LayoutError, match="unknown layout preset '2s'"):
        layout_preset("2s")


def test_modes_activate_segments():
    d, s = layout_1s(), layout_1s(mode="speech_only")
    assert [d.is_active(x) for x in d.segments] == [True] * 5
    # as released: one image slot, dummy actions, no windows (a question image stays visible)
    assert summary(s) == [
        ("speech_in", "speech", "input", 5, "embeddings", None, "empty"),
        ("image", "image", "input", 625, "tokens", None, "empty"),
        ("text_out", "text", "output", 8, "tokens", None, "silence"),
        ("action_out", "action", "output", 10, "frames", None, "dummy_action"),
    ]
    assert [s.is_active(x) for x in s.segments] == [True, True, True, False]
    assert s.name == "ellsa_1s_speech_only" and s.experts == ("speech", "action")
    switched = d.with_mode("speech_only")  # same segments, images and actions inactive
    assert [switched.is_active(x) for x in switched.segments] == [True, False, False, True, False]
    assert [x.budget for x in layout_048s(mode="speech_only").segments] == [2, 625, 4, 5]
    with pytest.raises(LayoutError, match="mode must be one of"):
        layout_1s(mode="text_only")


ROUTES = {
    # variant: (expert order, prompt, speech_in, image_front, image_wrist, text_out, action_out)
    "two": (("speech", "action"), "speech", "speech", "action", "action", "speech", "action"),
    "sva": (
        ("speech", "vision", "action"),
        "speech",
        "speech",
        "vision",
        "vision",
        "speech",
        "action",
    ),
    "sta": (("speech", "text", "action"), "text", "speech", "action", "action", "text", "action"),
    "four": (
        ("speech", "vision", "text", "action"),
        "text",
        "speech",
        "vision",
        "vision",
        "text",
        "action",
    ),
    "dense": (("dense",), "dense", "dense", "dense", "dense", "dense", "dense"),
}


@pytest.mark.parametrize("variant", sorted(ROUTES))
def test_variants_differ_only_in_routing(variant):
    lay = layout_1s(variant=variant)
    order, *experts = ROUTES[variant]
    assert lay.experts == order
    assert [s.expert for s in lay.all_segments] == experts
    base = layout_1s(variant="two")

    def strip(layout):
        return [replace(s, expert="x") for s in layout.all_segments]

    assert strip(lay) == strip(base)
    assert TimeBlockLayout.from_config(lay.to_config()) == lay


def test_special_tokens_follow_their_segments_expert():
    two = layout_1s()
    assert two.special_tokens_for("speech") == [
        tk.PROMPT_START, tk.PROMPT_END, tk.SPEECH_START, tk.SPEECH_END, tk.TEXT_START, tk.TEXT_END, tk.SILENCE,
    ]  # fmt: skip
    assert two.special_tokens_for("action") == [
        tk.IMAGE_START, tk.IMAGE_END, tk.ACTION_START, tk.ACTION_END,
    ]  # fmt: skip
    sta = layout_1s(variant="sta")
    assert sta.special_tokens_for("speech") == [tk.SPEECH_START, tk.SPEECH_END]
    assert sta.special_tokens_for("text") == [
        tk.PROMPT_START, tk.PROMPT_END, tk.TEXT_START, tk.TEXT_END, tk.SILENCE,
    ]  # fmt: skip
    assert sorted(layout_1s(variant="dense").special_tokens_for("dense")) == sorted(
        tk.ALL_SPECIAL_TOKENS
    )
    with pytest.raises(LayoutError, match="no expert 'vision'"):
        two.special_tokens_for("vision")


def test_internal_names_cannot_be_confused_with_llm_bos_eos():
    assert PAPER_NAMES[tk.SPEECH_START] == "<bos>" and PAPER_NAMES[tk.SPEECH_END] == "<eos>"
    for name in tk.ALL_SPECIAL_TOKENS:
        assert name.startswith("<|") and name.endswith("|>")
        assert name not in (
            "<s>",
            "</s>",
            "<bos>",
            "<eos>",
            "<|begin_of_text|>",
            "<|end_of_text|>",
            "<|endoftext|>",
        )
    assert len(set(PAPER_NAMES.values())) == len(PAPER_NAMES) == 11
    assert set(PRESET_SPECS) == {"speech", "image", "text", "action"}


def test_a_segment_takes_its_modality_spec_and_refuses_disagreement():
    touch = ModalitySpec(
        "touch", "embeddings", "<|touch_start|>", "<|touch_end|>", unit="embeddings", role="touch"
    )
    cfg = {
        "block_seconds": 1.0,
        "segments": [{"name": "touch_in", "modality": "touch", "io": "input", "budget": 4}],
    }
    lay = TimeBlockLayout.from_config(cfg, specs={"touch": touch})
    seg = lay.segment("touch_in")
    assert (seg.start_token, seg.end_token, seg.content, seg.expert) == (
        "<|touch_start|>",
        "<|touch_end|>",
        "embeddings",
        "touch",
    )
    with pytest.raises(LayoutError, match="modality 'touch' has no spec here"):
        TimeBlockLayout.from_config(cfg)
    with pytest.raises(LayoutError, match="modality 'touch' is not registered"):
        TimeBlockLayout.from_config(cfg, specs={"text": PRESET_SPECS["text"]})
    bad = {**cfg, "segments": [{**cfg["segments"][0], "end_token": "<|touch_stop|>"}]}
    with pytest.raises(
        LayoutError, match=r"end_token='<\|touch_stop\|>' disagrees with modality 'touch'"
    ):
        TimeBlockLayout.from_config(bad, specs={"touch": touch})


def test_with_experts_by_role_and_by_segment():
    lay = layout_1s().with_experts({"vision": "vision", "image_wrist": "wrist"})
    assert [s.expert for s in lay.segments] == ["speech", "vision", "wrist", "speech", "action"]
    assert lay.experts == ("speech", "vision", "wrist", "action")
    with pytest.raises(LayoutError, match=r"\['camera'\] name neither a segment"):
        layout_1s().with_experts({"camera": "x"})
    with pytest.raises(LayoutError, match="unknown expert variant 'three'"):
        layout_1s().with_variant("three")
    assert set(EXPERT_VARIANTS) == set(ROUTES)


@pytest.mark.parametrize("name, preset", [("ellsa_1s", layout_1s), ("ellsa_048s", layout_048s)])
def test_hydra_configs_build_the_presets(name, preset):
    cfg = OmegaConf.load(CONF / f"{name}.yaml")
    assert TimeBlockLayout.from_config(cfg) == preset()
    cfg.variant = "sta"
    assert TimeBlockLayout.from_config(cfg) == preset(variant="sta")
    so = OmegaConf.load(CONF / f"{name}_speech_only.yaml")
    assert TimeBlockLayout.from_config(so) == preset(mode="speech_only")
    so.variant = "dense"
    assert TimeBlockLayout.from_config(so) == preset(mode="speech_only", variant="dense")
    plain = preset().to_config()
    assert TimeBlockLayout.from_config(plain) == preset()


def test_config_errors_name_the_problem():
    cfg = layout_1s().to_config()
    with pytest.raises(LayoutError, match=r"unknown key\(s\) \['colour'\]"):
        TimeBlockLayout.from_config({**cfg, "colour": "red"})
    bad = {**cfg, "segments": [{**cfg["segments"][1], "history": 0}]}
    with pytest.raises(LayoutError, match="history must be >= 1"):
        TimeBlockLayout.from_config(bad)
    bad = {
        **cfg,
        "segments": [{"name": "speech_out", "modality": "speech", "io": "output", "budget": 5}],
    }
    with pytest.raises(LayoutError, match="output segment must hold token ids"):
        TimeBlockLayout.from_config(bad)
    bad = {**cfg, "segments": [{"name": "touch", "modality": "touch", "io": "input"}]}
    with pytest.raises(LayoutError, match="modality 'touch' has no spec here"):
        TimeBlockLayout.from_config(bad)
    with pytest.raises(LayoutError, match=r"not in experts=\['speech'\]"):
        TimeBlockLayout.from_config({**cfg, "experts": ["speech"]})


def test_plugin_modality_segment():
    cfg = layout_1s().to_config()
    touch = {
        "name": "touch_in", "modality": "touch", "io": "input", "budget": 3, "content": "ids",
        "start_token": "<|touch_start|>", "end_token": "<|touch_end|>", "role": "action",
    }  # fmt: skip
    spec = ModalitySpec("touch", "ids", "<|touch_start|>", "<|touch_end|>", role="action")
    specs = {**PRESET_SPECS, "touch": spec}
    lay = TimeBlockLayout.from_config({**cfg, "segments": [*cfg["segments"], touch]}, specs=specs)
    assert lay.segment("touch_in").expert == "action" and lay.tag("touch_in") == 6
    assert "<|touch_start|>" in lay.special_tokens_for("action")


def test_attach_dict_vocab_ids_per_expert():
    lay = layout_1s()
    table = attach_dict(lay)
    assert table.ids("speech") == {
        tk.PROMPT_START: 1000, tk.PROMPT_END: 1001, tk.SPEECH_START: 1002, tk.SPEECH_END: 1003,
        tk.TEXT_START: 1004, tk.TEXT_END: 1005, tk.SILENCE: 1006,
    }  # fmt: skip
    assert table.ids("action") == {
        tk.IMAGE_START: 2000, tk.IMAGE_END: 2001, tk.ACTION_START: 2002, tk.ACTION_END: 2003,
    }  # fmt: skip
    assert table.token("speech", 1006) == tk.SILENCE and table.token("speech", 5) is None
    with pytest.raises(
        SpecialTokenError, match="expert 'action' has no special token '<|silence|>'"
    ):
        table.id("action", tk.SILENCE)
    with pytest.raises(LayoutError, match=r"routes segments to expert\(s\) \['action'\]"):
        lay.attach({"speech": DictVocab(10)})


def test_attach_rejects_colliding_ids():
    class Broken:
        def add_special_tokens(self, tokens):
            return dict.fromkeys(tokens, 7)

    with pytest.raises(SpecialTokenError, match="maps both"):
        layout_1s(variant="dense").attach({"dense": Broken()})


def tiny_llama(vocab, seed):
    cfg = LlamaConfig(
        vocab_size=vocab, hidden_size=32, intermediate_size=48, num_hidden_layers=1,
        num_attention_heads=2, num_key_value_heads=1, head_dim=16, max_position_embeddings=4096,
    )  # fmt: skip
    return Expert.from_config("x", cfg, seed=seed)


def test_attach_real_experts_grows_their_vocabularies():
    lay = layout_1s()
    speech, action = tiny_llama(50, 0), tiny_llama(70, 1)
    speech.name, action.name = "speech", "action"
    table = lay.attach([speech, action])
    assert speech.vocab_size == 57 and action.vocab_size == 74
    assert sorted(table.ids("speech").values()) == list(range(50, 57))
    assert sorted(table.ids("action").values()) == list(range(70, 74))
    # attaching again finds the same ids and adds nothing
    again = lay.attach({"speech": speech, "action": action})
    assert again == table and speech.vocab_size == 57
