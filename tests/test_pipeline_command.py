"""``sa-moe pipeline``: the plan of child commands per size, forwarded overrides, the skip of a
complete step, a failing step named with its log; the whole tiny pipeline end to end (slow)."""

from __future__ import annotations

import json

import pytest
from rich.console import Console

from sa_moe.commands.pipeline import PipelineError, forwarded, pipeline_command, plan
from sa_moe.conf import compose

QUIET = Console(file=open("/dev/null", "w"))  # noqa: SIM115


def _cfg(*extra: str):
    return compose(["experiment=ellsa", *extra])


def test_the_plan_chains_the_stages_with_the_size_recipes(tmp_path) -> None:
    given = [
        "experiment=ellsa",
        "size=tiny",
        "seed=3",
        "pipeline.episodes=12",
        "out=x",
        "train=stage2",
        "episodes=7",
        "hydra.run.dir=y",
        "run.threads=1",
    ]
    cfg = compose([*given[:3], "pipeline.episodes=12"])
    steps = {s.name: s for s in plan(cfg, tmp_path, given)}
    assert list(steps) == ["data", "data_val", "stage1", "stage2", "stage3", "export", "eval"]
    assert forwarded(given) == ["experiment=ellsa", "size=tiny", "seed=3", "run.threads=1"]
    data = steps["data"].argv
    assert data[:2] == ["data", "generate"] and "episodes=12" in data and "seed=3" in data
    assert f"out={tmp_path / 'data' / 'train'}" in data and "split=train" in data
    s1, s2, s3 = steps["stage1"].argv, steps["stage2"].argv, steps["stage3"].argv
    assert "train=tiny_stage1" in s1 and "train.expert=speech" in s1
    assert "train=tiny" in s2 and f"train.init={tmp_path / 'stage1_speech'}" in s2
    assert "train.tasks=null" in s2
    assert "train=tiny_stage3" in s3 and "speech_output=embedded" in s3
    assert f"train.init={tmp_path / 'stage2'}" in s3
    for argv in (s1, s2, s3):  # the user's recipe choice and out are the pipeline's own
        assert "train=stage2" not in argv and "out=x" not in argv and "episodes=7" not in argv
    assert steps["export"].argv == [
        "export",
        str(tmp_path / "stage3"),
        f"out={tmp_path / 'export'}",
    ]
    ev = steps["eval"].argv
    assert f"checkpoint={tmp_path / 'export'}" in ev and "episodes=10" in ev
    assert f"eval.asr_judge={tmp_path / 'stage1_speech'}" in ev
    budgets = {s.name: s.info.get("max_steps") for s in plan(cfg, tmp_path, given)}
    assert budgets["stage1"] == 40 and budgets["stage2"] == 50  # the tiny recipes' own
    cfg2 = compose(["experiment=ellsa", "size=tiny", "pipeline.max_steps={stage2: 7}"])
    budgets = {s.name: s.info.get("max_steps") for s in plan(cfg2, tmp_path, ["train.max_steps=3"])}
    assert budgets["stage2"] == 7 and budgets["stage3"] == 3  # the pipeline's, then the override
    small = {
        s.name: s.argv for s in plan(compose(["experiment=ellsa", "size=small"]), tmp_path, [])
    }
    assert "train=small_stage2" in small["stage2"] and "train=small_stage3" in small["stage3"]
    # leaving stage 1 out: stage 2 starts from scratch (no train.init of a run that is not there)
    cfg = compose(["experiment=ellsa", "size=tiny", "pipeline.steps=[stage2,stage3]"])
    steps = {s.name: s.argv for s in plan(cfg, tmp_path / "b", [])}
    assert list(steps) == ["stage2", "stage3"]
    assert not any(a.startswith("train.init=") for a in steps["stage2"])
    # an ablation sweep's pipeline: stage 2 and its evaluation on a shared dataset
    cfg = compose(
        ["experiment=dense", "size=tiny", "pipeline.steps=[stage2,eval]", "pipeline.data_dir=/d"]
    )
    steps = {s.name: s.argv for s in plan(cfg, tmp_path / "c", [])}
    assert "train.data=[/d/train]" in steps["stage2"]
    assert f"checkpoint={tmp_path / 'c' / 'stage2'}" in steps["eval"]
    with pytest.raises(PipelineError, match="eval needs a model"):
        plan(compose(["experiment=ellsa", "pipeline.steps=[data,eval]"]), tmp_path, [])


def test_bad_pipeline_settings_are_named_before_anything_runs(tmp_path) -> None:
    with pytest.raises(PipelineError, match=r"'stage4'.*the steps are data, stage1"):
        pipeline_command(
            _cfg("size=tiny", "pipeline.steps=[data,stage4]", f"out={tmp_path}/a"), QUIET, []
        )
    with pytest.raises(PipelineError, match="pipeline.recipes.stage1"):
        from omegaconf import open_dict

        cfg = _cfg("size=tiny")
        with open_dict(cfg):
            cfg.size.name = "medium"
        plan(cfg, tmp_path, [])
    with pytest.raises(PipelineError, match="must map task -> weight"):
        plan(_cfg("size=tiny", "pipeline.tasks=null"), tmp_path, [])
    assert not (tmp_path / "a").exists()


def test_a_complete_step_is_skipped_and_a_failing_one_names_its_log(tmp_path) -> None:
    out = tmp_path / "run"
    extra = [
        "size=tiny",
        "pipeline.steps=[data]",
        "pipeline.episodes=2",
        "pipeline.val_episodes=0",
        "pipeline.progress=false",
        "pipeline.tasks={asr: 1}",
        f"out={out}",
    ]
    state = pipeline_command(_cfg(*extra), QUIET, ["experiment=ellsa", "size=tiny"])
    assert state["steps"]["data"]["status"] == "done" and "data_val" not in state["steps"]
    first = state["steps"]["data"]["seconds"]
    info = json.loads((out / "data" / "train" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2
    again = pipeline_command(_cfg(*extra), QUIET, ["experiment=ellsa", "size=tiny"])
    assert again["steps"]["data"].get("skipped") is True
    assert again["steps"]["data"]["seconds"] == first
    md = (out / "pipeline.md").read_text()
    assert "| data | skipped (complete) |" in md
    # the same dataset planned with another mixture is not this step's output
    other = _cfg(*extra[:-2], "pipeline.tasks={asr: 5}", f"out={out}")  # dicts merge: a weight
    step = plan(other, out, [])[0]
    assert step.name == "data" and not step.complete()
    # a step that fails: the pipeline stops naming it, its log and the way on
    bad = [
        "size=tiny",
        "pipeline.steps=[stage2]",
        "pipeline.progress=false",
        "pipeline.val_episodes=0",
        f"out={tmp_path / 'bad'}",
        "pipeline.data_dir=/nonexistent",
    ]
    with pytest.raises(
        PipelineError, match=r"step stage2 failed \(exit 1\); its log is .*stage2\.log"
    ):
        pipeline_command(_cfg(*bad), QUIET, ["experiment=ellsa", "size=tiny"])
    doc = json.loads((tmp_path / "bad" / "pipeline.json").read_text())
    assert doc["steps"]["stage2"]["status"] == "failed"


@pytest.mark.slow
def test_the_tiny_pipeline_end_to_end(tmp_path) -> None:
    """data -> stage 1 -> 2 -> 3 -> export -> eval at size=tiny with a few steps each; the
    export holds the whole chain and speaks; rerunning skips every step."""
    out = tmp_path / "pipe"
    extra = [
        "size=tiny",
        "pipeline.episodes=24",
        "pipeline.val_episodes=6",
        "pipeline.eval_episodes=1",
        "pipeline.max_steps={stage1: 4, stage2: 4, stage3: 4}",
        "pipeline.eval_tasks=[spoken_qa]",
        "pipeline.progress=false",
        f"out={out}",
    ]
    state = pipeline_command(_cfg(*extra), QUIET, ["experiment=ellsa", "size=tiny"])
    assert all(s["status"] == "done" for s in state["steps"].values())
    doc = json.loads((out / "export" / "export.json").read_text())
    assert "speech_output" in json.dumps(doc)
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    assert metrics["checkpoint"] and metrics["asr_judge"]["path"].endswith("stage1_speech")
    curves = json.loads((out / "learning_curves.json").read_text())["runs"]
    assert set(curves) == {"stage1", "stage2", "stage3"} and curves["stage2"]["steps"] == 4
    assert "learning_curves.png" in (out / "pipeline.md").read_text()
    again = pipeline_command(_cfg(*extra), QUIET, ["experiment=ellsa", "size=tiny"])
    assert all(s.get("skipped") for s in again["steps"].values())
