"""Every shipped experiment composes and builds at size=tiny; size=paper loads local checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sa_moe.build import BuildError, build, parameter_counts
from sa_moe.conf import compose, experiment_names
from sa_moe.runtime import BlockInput, DuplexSession
from sa_moe.sequence.timeline import BlockEvents, EpisodeTimeline

# experiment -> (experts in route order, block seconds, expert of each block segment in order
# speech_in, image_front, image_wrist, text_out, action_out; then the prompt's expert, encoder)
EXPECTED = {
    "ellsa": (
        ["speech", "action"],
        1.0,
        "speech action action speech action",
        "speech",
        "MambaStreamingEncoder",
    ),
    "ellsa_sva": (
        ["speech", "vision", "action"],
        1.0,
        "speech vision vision speech action",
        "speech",
        "MambaStreamingEncoder",
    ),
    "ellsa_sta": (
        ["speech", "text", "action"],
        1.0,
        "speech action action text action",
        "text",
        "MambaStreamingEncoder",
    ),
    "ellsa_block048": (
        ["speech", "action"],
        0.48,
        "speech action action speech action",
        "speech",
        "MambaStreamingEncoder",
    ),
    "dense": (["dense"], 1.0, "dense dense dense dense dense", "dense", "MambaStreamingEncoder"),
    "ellsa_encoder_swap": (
        ["speech", "action"],
        1.0,
        "speech action action speech action",
        "speech",
        "CausalTransformerEncoder",
    ),
    "speech_alone": (["speech"], 1.0, "speech speech", "speech", "MambaStreamingEncoder"),
    "action_alone": (["action"], 1.0, "action action action", "action", None),
    "ellsa_calvin": (
        ["speech", "action"],
        1.0,
        "speech action action speech action",
        "speech",
        "CausalTransformerEncoder",
    ),
}


#: the two-block loss of each experiment at size=tiny (torch 2.13 CPU, fp32)
LOSS = {
    "dense": 7.940442,
    "ellsa": 7.931893,
    "ellsa_block048": 7.953778,
    "ellsa_calvin": 7.948677,
    "ellsa_encoder_swap": 7.948554,
    "ellsa_sta": 7.931343,
    "ellsa_sva": 7.958877,
    "speech_alone": 7.661169,
    "action_alone": 8.380470,
}


def test_every_shipped_experiment_has_expectations() -> None:
    assert sorted(EXPECTED) == experiment_names()


def _two_block_forward(system) -> torch.Tensor:
    """Audio -> speech modality (fbank, encoder, adapter) -> 2-block sequence -> SA-MoE loss,
    over whichever of speech_in / text_out / action_out the layout has."""
    layout = system.layout
    names = {s.name for s in layout.segments}
    content: dict[str, object] = {}
    if "speech_in" in names:
        speech = system.encoders["speech_frontend"]
        samples = speech.block.block_samples
        t = torch.arange(2 * samples) / 16000.0
        audio = 0.3 * torch.sin(2 * torch.pi * (200.0 + 300.0 * t) * t) + 0.01 * torch.randn(
            t.shape
        )
        emb = speech.utterance_embeddings(audio)
        per_block = layout.segment("speech_in").budget
        assert emb.shape == (
            2 * per_block,
            system.experts[layout.segment("speech_in").expert].hidden_size,
        )
        content["speech_in"] = [emb[b * per_block : (b + 1) * per_block].detach() for b in range(2)]
    if "text_out" in names:
        content["text_out"] = [[5, 6, 7]] * 2
    if "action_out" in names:
        start = system.token_ids.id(layout.segment("action_out").expert, "<|action_start|>")
        content["action_out"] = [[start - 1, start - 2]] * 2
    blocks = [BlockEvents({k: v[b] for k, v in content.items()}) for b in range(2)]
    batch = system.sequence_builder().build(EpisodeTimeline(blocks, prompt_ids=[1, 2]))
    out = system.model(**batch.model_inputs())
    return system.model.loss(out, batch.labels)


@pytest.mark.parametrize("experiment", experiment_names())
def test_experiment_builds_at_tiny_size(experiment: str) -> None:
    experts, seconds, segment_experts, prompt_expert, encoder = EXPECTED[experiment]
    cfg = compose([f"experiment={experiment}", "size=tiny"])
    assert cfg.name == experiment
    system = build(cfg, parts=("model", "layout", "encoders", "modalities", "tokenizers"))
    assert system.model.names == experts == list(system.layout.experts)
    assert system.layout.block_seconds == seconds
    assert " ".join(s.expert for s in system.layout.segments) == segment_experts
    assert system.layout.prompt.expert == prompt_expert
    if encoder is None:
        assert "speech" not in system.encoders and "speech" not in system.modalities
    else:
        assert type(system.encoders["speech"]).__name__ == encoder
        speech = system.encoders["speech_frontend"]
        assert speech.encoder is system.encoders["speech"]
        assert speech.expert is system.experts[system.layout.segment("speech_in").expert]
        assert speech.block.block_seconds == seconds
    g = system.model.geometry
    assert (g.num_hidden_layers, g.num_attention_heads, g.num_key_value_heads, g.head_dim) == (
        2,
        4,
        2,
        16,
    )
    counts = parameter_counts(system)
    assert sum(counts[n] for n in experts) == sum(p.numel() for p in system.model.parameters())
    torch.manual_seed(0)
    loss = _two_block_forward(system)
    # pinned: random-init experts from their seeds, one fixed input (changes only when a model,
    # a tokenizer, the layout or the vocabulary placement changes, which must be deliberate)
    assert loss.item() == pytest.approx(LOSS[experiment], rel=1e-4), loss.item()
    # ... and every experiment streams: one block through a duplex session
    session = DuplexSession(system, max_action_tokens=4)
    rng = np.random.default_rng(0)
    obs = {k: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for k in session.observation_keys}
    out = session.step(BlockInput(np.zeros(round(16000 * seconds), np.float32), obs))
    assert set(out.items[0].outputs) == {s.name for s in system.layout.output_segments}


def test_block048_budgets() -> None:
    layout = build(compose(["experiment=ellsa_block048"]), parts=("layout",)).layout
    budgets = {s.name: s.budget for s in layout.segments}
    assert budgets == {
        "speech_in": 2,
        "image_front": 625,
        "image_wrist": 625,
        "text_out": 4,
        "action_out": 5,
    }


def _base_weights(expert) -> dict[str, torch.Tensor]:
    n = expert.base_vocab_size
    sd = expert.hf_model.state_dict()
    return {k: (v[:n] if v.shape[0] == expert.vocab_size else v) for k, v in sd.items()}


@pytest.mark.parametrize(
    ("experiment", "a", "b"), [("ellsa_sva", "vision", "action"), ("ellsa_sta", "speech", "text")]
)
def test_separated_experts_start_from_the_same_model(experiment: str, a: str, b: str) -> None:
    system = build(compose([f"experiment={experiment}"]), parts=("model", "layout"))
    wa, wb = _base_weights(system.experts[a]), _base_weights(system.experts[b])
    assert wa.keys() == wb.keys()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    # ... as separate parameters: training one leaves the other alone
    pa = dict(system.experts[a].named_parameters())
    pb = dict(system.experts[b].named_parameters())
    assert all(pa[k].data_ptr() != pb[k].data_ptr() for k in pa)


def test_dense_can_start_from_the_action_expert() -> None:
    system = build(
        compose(["experiment=dense", "experts.dense.source=univla_libero"]), parts=("model",)
    )
    assert system.experts["dense"].hidden_size == 96


def test_paper_size_names_every_missing_checkpoint() -> None:
    with pytest.raises(BuildError) as info:
        build(compose(["experiment=ellsa_sva", "size=paper"]), parts=("model",))
    assert str(info.value) == (
        "experiment 'ellsa_sva' at size=paper loads local checkpoints that are not set: "
        "paths.speech_llm, paths.univla_libero; pass each as "
        "paths.<key>=/local/save_pretrained/dir (nothing is downloaded), or use size=tiny"
    )
    with pytest.raises(BuildError, match=r"paths.speech_llm='/nonexistent/llama' does not exist"):
        build(
            compose(["experiment=dense", "size=paper", "paths.speech_llm=/nonexistent/llama"]),
            parts=("model",),
        )


def test_paper_size_loads_local_checkpoints(tmp_path) -> None:
    tiny = build(compose(["experiment=ellsa"]), parts=("model",))
    for name, source in [("speech", "speech_llm"), ("action", "univla_libero")]:
        tiny.experts[name].save_pretrained(tmp_path / source)
    cfg = compose(
        [
            "experiment=ellsa_sva",
            "size=paper",
            "size.dtype=float32",
            f"paths.speech_llm={tmp_path / 'speech_llm'}",
            f"paths.univla_libero={tmp_path / 'univla_libero'}",
        ]
    )
    system = build(cfg, parts=("model",))
    assert system.model.names == ["speech", "vision", "action"]
    for name, ref in [("speech", "speech"), ("vision", "action"), ("action", "action")]:
        got, want = (
            system.experts[name].hf_model.state_dict(),
            tiny.experts[ref].hf_model.state_dict(),
        )
        assert all(torch.equal(got[k], want[k]) for k in want)
    with pytest.raises(BuildError, match="has no config.json"):
        build(
            compose(["experiment=dense", "size=paper", f"paths.speech_llm={tmp_path}"]),
            parts=("model",),
        )


def test_no_experiment_is_a_clear_error() -> None:
    with pytest.raises(
        BuildError, match=r"model.experts is empty: no experiment selected\? pass experiment=<name>"
    ):
        build(compose([]), parts=("model",))


def test_layout_expert_order_must_match_the_model() -> None:
    with pytest.raises(
        BuildError,
        match=r"layout 'ellsa_1s' routes to experts \['speech', 'vision', 'action'\] "
        r"but model.experts is \['speech', 'action'\]",
    ):
        build(compose(["experiment=ellsa", "layout.variant=sva"]), parts=("layout",))


def test_unknown_plugin_in_config_gives_did_you_mean() -> None:
    from sa_moe.registry import UnknownPluginError

    with pytest.raises(
        UnknownPluginError,
        match=r"unknown encoder 'mamba_streamin'; did you mean 'mamba_streaming'\?",
    ):
        build(
            compose(["experiment=ellsa", "encoders.speech._plugin_=mamba_streamin"]),
            parts=("encoders",),
        )


def test_expert_interpolation_only_inside_build() -> None:
    from omegaconf import OmegaConf

    cfg = OmegaConf.create({"x": "${expert:speech,hidden_size}"})
    with pytest.raises(Exception, match=r"resolved only inside sa_moe.build.build\(\)"):
        _ = cfg.x


@pytest.mark.parametrize(
    ("experiment", "env_class", "module"),
    [
        ("ellsa", "TabletopEnv", "sa_moe.plugins.envs.tabletop.env"),
        ("ellsa_calvin", "PlayTableEnv", "sa_moe.plugins.envs.playtable.env"),
    ],
)
def test_experiment_env_is_built_from_its_registered_name(experiment, env_class, module) -> None:
    env = build(compose([f"experiment={experiment}"]), parts=("env",)).env
    try:
        assert (type(env).__name__, type(env).__module__) == (env_class, module)
    finally:
        env.close()


def test_unknown_build_part() -> None:
    with pytest.raises(BuildError, match=r"unknown part\(s\) \['modle'\]"):
        build(compose(["experiment=ellsa"]), parts=("modle",))


def test_refs_name_what_was_built() -> None:
    cfg = compose(["experiment=ellsa", "encoders.speech_frontend._refs_.encoder=encoders.speach"])
    with pytest.raises(BuildError) as info:
        build(cfg, parts=("model", "encoders", "modalities"))
    assert str(info.value).startswith(
        "encoders.speech_frontend._refs_.encoder: 'encoders.speach' is not built (yet); refs name an "
        "object built earlier: experts.speech, experts.action, tokenizers.text, tokenizers.image, "
        "tokenizers.action, encoders.speech"
    )
