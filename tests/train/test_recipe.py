"""The train config node: recipes parse, bad settings are refused by name, the schedule."""

from __future__ import annotations

import pytest
import torch

from sa_moe.conf import CONF_DIR, compose
from sa_moe.model.lora import KINDS, UnknownKindError, check_kinds
from sa_moe.train.recipe import Recipe, Schedule, TrainConfigError

torch.set_num_threads(1)

RECIPES = sorted(p.stem for p in (CONF_DIR / "train").glob("*.yaml"))


@pytest.mark.parametrize("recipe", RECIPES)
def test_every_shipped_recipe_parses(recipe: str) -> None:
    r = Recipe.from_config(compose(["experiment=ellsa", f"train={recipe}"]).train)
    assert set(r.trainable) <= set(KINDS) and set(r.frozen) <= set(KINDS)
    assert r.batch_size % r.micro_batch_size == 0


def test_paper_recipes_and_the_tiny_default() -> None:
    cfg = compose(["experiment=ellsa"])
    tiny = Recipe.from_config(cfg.train)  # size=tiny trains the tiny recipe by default
    assert (tiny.batch_size, tiny.max_steps, tiny.precision) == (2, 50, "fp32")
    assert "base" in tiny.trainable and tiny.tasks == {
        "asr": 1.0,
        "spoken_qa": 1.0,
        "speech_manipulation": 1.0,
    }
    s2 = Recipe.from_config(compose(["experiment=ellsa", "train=stage2"]).train)
    assert (s2.batch_size, s2.lr, s2.max_steps, s2.betas) == (1024, 4e-4, 500, (0.9, 0.95))
    assert s2.trainable == ("adapter", "lora", "new_token_rows") and len(s2.tasks) == 7
    assert s2.schedule.warmup_steps == 5


@pytest.fixture(scope="module")
def tiny_train() -> dict:
    return dict(compose(["experiment=ellsa"]).train)


def _recipe(base: dict, **train) -> Recipe:
    return Recipe.from_config({**base, **train})


@pytest.mark.parametrize(
    ("train", "match"),
    [
        (
            {"btach_size": 4},
            r"unknown train key\(s\) \['btach_size'\] \(did you mean 'batch_size'\?\)",
        ),
        (
            {"trainable": ["lora", "adaptor"]},
            r"'adaptor': did you mean 'adapter'\?.*the kinds are base, lora",
        ),
        ({"trainable": ["lora"], "frozen": ["lora"]}, r"\['lora'\] are in both"),
        ({"trainable": []}, r"train.trainable is empty"),
        (
            {"batch_size": 6, "micro_batch_size": 4},
            r"micro_batch_size=4 must divide train.batch_size=6",
        ),
        ({"keep": 1}, r"train.keep=1: keep at least 2"),
        ({"precision": "fp16"}, r"train.precision='fp16'; choose one of fp32, bf16"),
        (
            {"optimizer": {"lr": 1e-3, "beta": [0.9, 0.9]}},
            r"unknown train.optimizer key\(s\) \['beta'\]",
        ),
        ({"schedule": {"decay": "cosine"}}, r"train.schedule.decay='cosine'"),
        ({"tasks": {"asr": -1}}, r"task 'asr' has weight -1"),
        ({"tasks": {"asr": 0}}, r"leaves no task with a weight > 0"),
        ({"max_steps": "ten"}, r"train.max_steps='ten' is not an integer"),
        ({"history": "window"}, r"train.history='window'; choose train.history=mask"),
    ],
)
def test_bad_settings_are_refused_by_name(tiny_train, train: dict, match: str) -> None:
    with pytest.raises(TrainConfigError, match=match):
        _recipe(tiny_train, **train)


def test_tasks_accept_a_list_and_the_kind_vocabulary_is_shared(tiny_train) -> None:
    assert _recipe(tiny_train, tasks=["asr", "spoken_qa"]).tasks == {"asr": 1.0, "spoken_qa": 1.0}
    assert _recipe(tiny_train, tasks=None).tasks is None
    # a command-line dict merges into the recipe's mixture: 0 leaves a task out
    merged = compose(["experiment=ellsa", "train.tasks={speech_manipulation: 0, asr: 2}"]).train
    assert Recipe.from_config(merged).tasks == {"asr": 2.0, "spoken_qa": 1.0}
    assert KINDS == (
        "base",
        "lora",
        "embeddings",
        "new_token_rows",
        "adapter",
        "encoder",
        "synthesizer_connector",
        "synthesizer",
    )
    with pytest.raises(UnknownKindError, match=r"unknown parameter kind\(s\) \['connector'\]"):
        check_kinds(["lora", "connector"], "train.trainable")


def test_schedule_is_a_closed_form_of_the_step() -> None:
    s = Schedule(lr=1.0, max_steps=100, warmup_fraction=0.1)
    assert s.warmup_steps == 10
    assert [s.lr_at(k) for k in (1, 5, 10, 11, 100)] == [0.1, 0.5, 1.0, 1.0, 1.0]
    d = Schedule(lr=1.0, max_steps=100, warmup_fraction=0.1, decay="linear", min_lr_ratio=0.1)
    assert d.lr_at(10) == 1.0 and d.lr_at(100) == pytest.approx(0.1)
    assert d.lr_at(55) == pytest.approx(0.55)
    assert Schedule(lr=2.0, max_steps=3, warmup_fraction=0.0).lr_at(1) == 2.0  # at least 1 step
