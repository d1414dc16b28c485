"""size=small: every shipped experiment builds and runs one forward; the small recipes check.

The default suite builds two experiments (ellsa and dense, about 1 s each); ``-m slow`` builds all.
"""

from __future__ import annotations

import math

import pytest
import torch

from sa_moe.builders import experiment
from sa_moe.cli import main
from sa_moe.conf import compose, experiment_names
from sa_moe.model.lora import KINDS
from sa_moe.sequence.timeline import BlockEvents, EpisodeTimeline
from sa_moe.train.recipe import Recipe

PARTS = ("model", "layout", "encoders", "modalities", "tokenizers")
DEFAULT = ("ellsa", "dense")
#: parameters per expert at size=small, after the layout's special tokens were added (pinned:
#: changes only when size/small.yaml or the layout's tokens change, which must be deliberate)
PARAMS = {"ellsa": {"speech": 4_001_024, "action": 9_050_496}, "dense": {"dense": 4_263_168}}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _one_block_loss(system) -> torch.Tensor:
    """1 s of audio -> the speech front end -> one block (+ prompt) -> the SA-MoE loss, over
    whichever of speech_in / text_out / action_out the layout has (images hold their fill)."""
    layout = system.layout
    names = {s.name for s in layout.segments}
    content: dict[str, object] = {}
    if "speech_in" in names:
        speech = system.encoders["speech_frontend"]
        t = torch.arange(speech.block.block_samples) / 16000.0
        audio = 0.3 * torch.sin(2 * torch.pi * 220.0 * t)
        with torch.no_grad():
            emb = speech.utterance_embeddings(audio)
        seg = layout.segment("speech_in")
        assert emb.shape == (seg.budget, system.experts[seg.expert].hidden_size)
        content["speech_in"] = emb
    if "text_out" in names:
        content["text_out"] = [5, 6, 7]
    if "action_out" in names:
        start = system.token_ids.id(layout.segment("action_out").expert, "<|action_start|>")
        content["action_out"] = [start - 1, start - 2]
    batch = system.sequence_builder().build(
        EpisodeTimeline([BlockEvents(content)], prompt_ids=[1, 2])
    )
    with torch.no_grad():
        out = system.model(**batch.model_inputs())
    for e, expert in enumerate(system.model.experts):
        assert out.logits[e].shape == (out.index[e].numel(), expert.vocab_size)
    return system.model.loss(out, batch.labels)


def _check(name: str) -> None:
    system = experiment(name, size="small", parts=PARTS)
    g = system.model.geometry
    assert (g.num_hidden_layers, g.num_attention_heads, g.num_key_value_heads, g.head_dim) == (
        4,
        4,
        2,
        64,
    )
    for expert in system.experts.values():  # wider than tiny (64 / 96)
        assert expert.hidden_size in (256, 384)
    if name in PARAMS:
        got = {n: sum(p.numel() for p in e.parameters()) for n, e in system.experts.items()}
        assert got == PARAMS[name]
    loss = _one_block_loss(system).item()
    # random init: about ln(vocab) (2048-4096 ids), never NaN
    assert math.isfinite(loss) and 6.5 < loss < 9.5, loss


@pytest.mark.parametrize("name", DEFAULT)
def test_experiment_builds_and_runs_at_small_size(name: str) -> None:
    _check(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in experiment_names() if n not in DEFAULT])
def test_every_other_experiment_builds_and_runs_at_small_size(name: str) -> None:
    _check(name)


def test_small_models_share_the_attention_geometry_and_sit_between_tiny_and_paper() -> None:
    small = compose(["size=small"]).size
    tiny = compose(["size=tiny"]).size
    assert sorted(small.models) == sorted(tiny.models)
    assert set(small) == set(tiny)  # every key tiny has
    keys = ("num_hidden_layers", "num_attention_heads", "num_key_value_heads", "head_dim")
    geometries = {tuple(m[k] for k in keys) for m in small.models.values()}
    assert geometries == {(4, 4, 2, 64)}
    for source, m in small.models.items():
        t = tiny.models[source]
        assert t.hidden_size < m.hidden_size < 4096
        assert m.vocab_size == t.vocab_size  # tiny's tokenizers and vocab layout fit unchanged
    assert tiny.lora_rank < small.lora_rank < compose(["size=paper"]).size.lora_rank


def test_describe_builds_at_small_size(capsys) -> None:
    assert main(["describe", "experiment=ellsa", "size=small"]) == 0
    out = capsys.readouterr().out
    assert "size small" in " ".join(out.split())


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_small_recipes_have_the_stage_keys_and_train_the_base(stage: int) -> None:
    small = compose([f"train=small_stage{stage}"]).train
    paper = compose([f"train=stage{stage}"]).train
    assert set(paper) <= set(small)
    for key in ("micro_batch_size", "max_grad_norm", "log_every", "save_every", "val_every"):
        assert key in small
    recipe = Recipe.from_config(small)  # the trainer's own check of every key
    assert recipe.stage == stage and recipe.precision == "fp32"
    assert set(recipe.trainable) <= set(KINDS) and set(recipe.frozen) <= set(KINDS)
    assert recipe.batch_size < paper.batch_size and recipe.max_steps <= 2000
    if stage in (1, 2):  # random-init experts: their base trains (a stand-in for pretraining)
        assert {"base", "embeddings", "lora"} <= set(recipe.trainable)
    else:
        assert "base" in recipe.frozen
