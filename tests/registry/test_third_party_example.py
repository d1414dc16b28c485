"""examples/third_party_plugin (sa-moe-touch), discovered as an installed distribution."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from sa_moe.build import build
from sa_moe.conf import compose
from sa_moe.registry import available, get_plugin_manager

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "third_party_plugin"


@pytest.fixture
def touch_installed(fake_dist):
    """sa-moe-touch as pip leaves it: a dist-info with its entry point, its code on sys.path."""
    fake_dist("sa-moe-touch", {}, {"touch": "sa_moe_touch.plugin"}, extra_path=EXAMPLE / "src")


def test_entry_point_declared_in_the_example_pyproject() -> None:
    text = (EXAMPLE / "pyproject.toml").read_text()
    assert '[project.entry-points.sa_moe]\ntouch = "sa_moe_touch.plugin"' in text


def test_example_is_discovered_with_its_package(touch_installed) -> None:
    pm = get_plugin_manager()
    assert "touch" in available("modality")
    assert "force_mlp" in available("encoder")
    assert "touch_llm" in available("expert")
    for kind, name in [("modality", "touch"), ("encoder", "force_mlp"), ("expert", "touch_llm")]:
        assert pm.entry(kind, name).package == "sa-moe-touch"
    assert [e.path for e in pm.config_searchpath() if e.package == "sa-moe-touch"] == [
        "pkg://sa_moe_touch.conf"
    ]
    assert not [p for p in pm.problems if p.package == "sa-moe-touch"]


def test_example_experiment_builds_3_experts_and_runs_a_forward_pass(touch_installed) -> None:
    from sa_moe.sequence.timeline import BlockEvents, EpisodeTimeline

    cfg = compose(["experiment=ellsa_touch"])
    system = build(cfg)
    assert system.model.names == ["speech", "action", "touch"]
    touch, speech = system.experts["touch"], system.experts["speech"]
    assert touch.geometry == speech.geometry and touch.hidden_size == 48 != speech.hidden_size
    seg = system.layout.segment("touch_in")  # tokens and content from the registered modality
    assert (seg.start_token, seg.end_token, seg.content, seg.expert) == (
        "<|touch_start|>",
        "<|touch_end|>",
        "embeddings",
        "touch",
    )
    enc = system.encoders["touch"]
    assert (enc.out_dim, enc.window, enc.embeddings_per_block) == (48, 25, 4)
    assert [s.expert for s in system.layout.segments] == [
        "speech", "touch", "action", "action", "speech", "action"
    ]  # fmt: skip
    # the env declares the rate (tabletop: 5 substeps per 20 Hz step = 100 Hz)
    assert system.modalities["touch"].encoder.rate_hz == 100.0

    torch.manual_seed(0)
    t = torch.arange(200, dtype=torch.float32) / 100.0  # 2 s of a 6-axis contact at 100 Hz
    readings = torch.stack(
        [torch.sin(t * (k + 1)) * (10.0 if k < 3 else 1.0) for k in range(6)], -1
    )
    touch_emb = enc(readings[None])[0]  # [8, 48]: 4 per block
    assert touch_emb.shape == (8, 48)
    # streaming: block-by-block encoding equals whole-stream encoding
    per_block = torch.cat([enc(readings[None, :100])[0], enc(readings[None, 100:])[0]])
    torch.testing.assert_close(per_block, touch_emb, rtol=0, atol=0)

    start = system.token_ids.id("action", "<|action_start|>")
    blocks = [
        BlockEvents(
            {
                "speech_in": torch.randn(5, speech.hidden_size),
                "text_out": [10 + b, 11 + b, "<|silence|>"],
                "action_out": [start - 5 - i for i in range(3)],
                "touch_in": touch_emb[4 * b : 4 * b + 4],
            }
        )
        for b in range(2)
    ]
    batch = system.sequence_builder().build(EpisodeTimeline(blocks, prompt_ids=[1, 2, 3]))
    routes = batch.expert_ids[0]
    assert int((routes == 2).sum()) == 2 * (4 + 2)  # touch rows: 4 embeddings + 2 boundary tokens
    out = system.model(**batch.model_inputs())
    assert [tuple(x.shape) for x in out.logits] == [
        (int((routes == e).sum()), system.experts[n].vocab_size)
        for e, n in enumerate(system.model.names)
    ]
    loss = system.model.loss(out, batch.labels)
    assert loss.item() == pytest.approx(LOSS_TOUCH, rel=1e-4), loss.item()


LOSS_TOUCH = 7.942633  # pinned: seeded experts and inputs, torch 2.13 CPU


def test_sa_moe_run_streams_the_touch_modality(touch_installed, tmp_path, monkeypatch) -> None:
    """`sa-moe run experiment=ellsa_touch env=tabletop`: the tabletop's gripper force/torque
    series flows through the plugin's modality and encoder into the touch expert, block by block,
    with no line of sa_moe/ knowing the plugin."""
    from sa_moe.commands.run import run_command
    from sa_moe.runtime import session as session_mod

    seen = []
    real = session_mod.DuplexSession.step

    def spy(self, inputs):
        out = real(self, inputs)
        seen.append((inputs.obs["robot0_gripper_force_torque"].shape, self.state.cache.meta))
        return out

    monkeypatch.setattr(session_mod.DuplexSession, "step", spy)
    cfg = compose(
        ["experiment=ellsa_touch", "env=tabletop", "run.seconds=3", "run.progress=false",
         f"out={tmp_path}"]
    )  # fmt: skip
    rec = run_command(cfg)["record"]
    assert len(rec.blocks) == 3 and rec.env_steps == sum(b.env_steps for b in rec.blocks) > 0
    # block 0 gets the reset's (zero) reading; then every step's 5 substeps of the last block
    assert seen[0][0] == (5, 6) and seen[1][0] == (rec.blocks[0].env_steps * 5, 6)
    tag = 1 + [s.name for s in build(cfg, parts=("layout",)).layout.segments].index("touch_in")
    meta = seen[-1][1]
    touch_rows = meta.segment[0] == tag
    # history 2, evicted at the block's end: the last block's 4 embeddings + 2 tokens remain
    assert int(touch_rows.sum()) == 4 + 2
    assert set(meta.expert[0][touch_rows].tolist()) == {2}  # routed to the touch expert
