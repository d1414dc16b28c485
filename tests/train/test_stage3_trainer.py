"""Stage 3 through ``sa-moe train``: the speech output trains (and only it), the loss falls, the
micro-batching does not change the step, a killed run resumes exactly, the checkpoint loads into
``sa-moe run``; ``train.expert`` builds the single-expert experiment; TensorBoard is optional."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest
import torch
import yaml
from rich.console import Console

from sa_moe.cli import main
from sa_moe.commands.train import train_command
from sa_moe.conf import compose
from sa_moe.data.generate import generate, make_plan
from sa_moe.train import Recipe, TrainConfigError, Trainer
from sa_moe.train.stage3 import Stage3Error, Stage3Trainer

torch.set_num_threads(1)
TASKS = {"spoken_qa": 1.0, "speaking_while_acting": 1.0}
SMALL_SO = [
    "speech_output=embedded",
    "speech_output.lm={d_model: 64, layers: 2, heads: 2, ff: 128}",
    "speech_output.decoder_hidden=64",
]
#: the tiny stage-3 run below (torch 2.13 CPU, fp32, 1 thread): steps 1 and 12
FIRST_LOSS, LAST_LOSS = 6.809229, 4.247533


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("stage3_data")
    plan = {**TASKS, "speech_manipulation": 1.0}  # one task that answers nothing: left out
    train = generate(root / "train", make_plan(plan, "train", 6), workers=1, progress=False)
    val = generate(root / "val", make_plan(TASKS, "validation", 2), workers=1, progress=False)
    return train, val


def _cfg(data, out: Path, *extra: str):
    return compose(
        [
            "experiment=ellsa",
            "size=tiny",
            *SMALL_SO,
            "train=tiny_stage3",
            "train.tasks=null",
            f"train.data=[{data[0]}]",
            f"train.val_data=[{data[1]}]",
            "train.batch_size=2",
            "train.micro_batch_size=2",
            "train.progress=false",
            "train.threads=1",
            f"out={out}",
            *extra,
        ]
    )


def _quiet() -> Console:
    return Console(file=open(os.devnull, "w"))  # noqa: SIM115


def _run(data, out: Path, *extra: str) -> Stage3Trainer:
    trainer = Stage3Trainer(_cfg(data, out, *extra), out, _quiet()).setup()
    trainer.train()
    return trainer


def _lines(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if x]


def test_stage3_trains_only_the_speech_output_and_lowers_its_loss(datasets, tmp_path) -> None:
    out = tmp_path / "run"
    trainer = Stage3Trainer(
        _cfg(datasets, out, "train.max_steps=12", "train.val_every=12", "train.save_every=6"),
        out,
        _quiet(),
    ).setup()
    # the speech-manipulation episodes speak nothing: left out before the batch order is made
    assert trainer.data.task_counts() == {"spoken_qa": 2, "speaking_while_acting": 2}
    experts = {n: p.detach().clone() for n, p in trainer.system.model.named_parameters()}
    so = {n: p.detach().clone() for n, p in trainer.speech_output.named_parameters()}
    trainer.train()
    steps = [m for m in trainer.history if "loss" in m]
    val = {m["step"]: m["val/loss"] for m in trainer.history if "val/loss" in m}
    print(
        f"\nstage 3 tiny: loss {steps[0]['loss']:.6f} -> {steps[-1]['loss']:.6f}, "
        f"val {val[0]:.6f} -> {val[12]:.6f}"
    )
    assert [m["step"] for m in steps] == list(range(1, 13))
    for m in steps:  # the loss is its two parts; the unit loss splits exactly by task
        assert m["loss"] == pytest.approx(m["unit_loss"] + m["mel_loss"], rel=1e-9)
        per_task = {k: v for k, v in m.items() if k.startswith("unit_loss/")}
        lo, hi = min(per_task.values()), max(per_task.values())
        assert per_task and lo - 1e-5 <= m["unit_loss"] <= hi + 1e-5
    assert steps[0]["loss"] == pytest.approx(FIRST_LOSS, abs=1e-3)
    assert steps[-1]["loss"] == pytest.approx(LAST_LOSS, abs=1e-3)
    assert val[12] < val[0] - 0.1  # 2 held-out answers: it generalises a little after 12 steps
    # before training the unit LM is near uniform over the 512 units + <eoc>: ln 513 = 6.24
    assert 5.5 < steps[0]["unit_loss"] < 7.0
    for n, p in trainer.system.model.named_parameters():
        assert torch.equal(p, experts[n]), n
    moved = [n for n, p in trainer.speech_output.named_parameters() if not torch.equal(p, so[n])]
    assert len(moved) == len(so)
    # the checkpoint holds the speech output only
    from safetensors import safe_open

    with safe_open(str(out / "checkpoints" / "12" / "model.safetensors"), "pt") as f:
        keys = list(f.keys())
    assert keys and all(k.startswith("speech_output.") for k in keys)
    assert len(keys) == len(so)


def test_micro_batches_give_the_same_step(datasets, tmp_path) -> None:
    whole = _run(datasets, tmp_path / "whole", "train.max_steps=2", "train.val_every=0")
    split = _run(
        datasets,
        tmp_path / "split",
        "train.max_steps=2",
        "train.val_every=0",
        "train.micro_batch_size=1",
    )
    a = [m for m in whole.history if "loss" in m]
    b = [m for m in split.history if "loss" in m]
    for x, y in zip(a, b, strict=True):
        assert x["loss"] == pytest.approx(y["loss"], abs=1e-6)
        assert x["grad_norm"] == pytest.approx(y["grad_norm"], rel=1e-5)


def test_stage3_resumes_exactly(datasets, tmp_path) -> None:
    full = _run(datasets, tmp_path / "full", "train.max_steps=6", "train.val_every=0")
    out = tmp_path / "cut"
    _run(datasets, out, "train.max_steps=3", "train.val_every=0", "train.save_every=3")
    resumed = _run(datasets, out, "train.max_steps=6", "train.val_every=0", "train.save_every=3")
    assert resumed.resumed_from is not None and resumed.resumed_from.name == "3"
    want = {m["step"]: m["loss"] for m in full.history if "loss" in m}
    got = {m["step"]: m["loss"] for m in _lines(out) if "loss" in m}
    assert sorted(got) == list(range(1, 7))
    for s in range(1, 7):
        assert got[s] == pytest.approx(want[s], abs=1e-6), s


def test_a_stage3_checkpoint_carries_its_init_chain_and_its_voice(datasets, tmp_path) -> None:
    """Stage 3 from a stage-2 run saves only the speech output; loading it loads the stage-2
    experts first, and a config without speech_output gets the trained one."""
    from safetensors.torch import load_file

    from sa_moe.checkpoints import CheckpointLoadError, build_with_checkpoint, open_checkpoint

    stage2 = tmp_path / "stage2"
    Trainer(
        compose(
            [
                "experiment=ellsa",
                "size=tiny",
                "train=tiny",
                f"train.data=[{datasets[0]}]",
                "train.val_data=[]",
                "train.val_every=0",
                "train.max_steps=1",
                "train.progress=false",
                "train.threads=1",
            ]
        ),
        stage2,
        _quiet(),
    ).setup().train()
    out = tmp_path / "stage3"
    _run(datasets, out, "train.max_steps=2", "train.val_every=0", f"train.init={stage2}")
    # stage 2 trains on after stage 3 started from it: stage 3 still loads the step it used
    Trainer(
        compose(
            [
                "experiment=ellsa",
                "size=tiny",
                "train=tiny",
                f"train.data=[{datasets[0]}]",
                "train.val_data=[]",
                "train.val_every=0",
                "train.max_steps=2",
                "train.progress=false",
                "train.threads=1",
            ]
        ),
        stage2,
        _quiet(),
    ).setup().train()
    assert (stage2 / "checkpoints" / "last").read_text().strip() == "2"
    state = json.loads((out / "checkpoints" / "2" / "state.json").read_text())
    assert state["init_step"] == str((stage2 / "checkpoints" / "1").resolve())
    cfg = compose(["experiment=ellsa", "size=tiny"])  # no speech_output given
    said: list[str] = []
    system = build_with_checkpoint(cfg, open_checkpoint(out), say=said.append)
    assert any("speaks with its trained speech_output (embedded_units)" in m for m in said)
    s3 = load_file(str(out / "checkpoints" / "2" / "model.safetensors"))
    s2 = load_file(str(stage2 / "checkpoints" / "1" / "model.safetensors"))
    assert all(k.startswith("speech_output.") for k in s3)
    for n, p in system.speech_output.named_parameters():
        assert torch.equal(p.detach(), s3[f"speech_output.{n}"]), n
    from sa_moe.train.params import collect_parameters

    by_name = {tp.name: tp.param for tp in collect_parameters(system, ["embeddings"])}
    assert len(s2) > 10 and any(k.startswith("experts.action.") for k in s2)
    for name, t in s2.items():  # every tensor stage 2 trained, as stage 2 saved it
        assert torch.equal(by_name[name].detach(), t), name
    # resumed after stage 2 moved on: stage 3 keeps the stage-2 step it started from
    _run(datasets, out, "train.max_steps=3", "train.val_every=0", f"train.init={stage2}")
    state3 = json.loads((out / "checkpoints" / "3" / "state.json").read_text())
    assert state3["init_step"] == state["init_step"]
    # another voice chosen on the command line: the experts load, the trained voice is left out
    said = []
    other = compose(["experiment=ellsa", "size=tiny", "speech_output=espeak_cascade"])
    build_with_checkpoint(other, open_checkpoint(out), say=said.append)
    assert any("its trained voice is not loaded" in m and "espeak_cascade" in m for m in said)
    # the chain's first run gone: named, with the way out
    import shutil

    shutil.rmtree(stage2)
    with pytest.raises(CheckpointLoadError, match="no longer exists.*sa-moe export"):
        build_with_checkpoint(cfg, open_checkpoint(out))


def test_stage3_refusals(datasets, tmp_path) -> None:
    # the plain trainer does not run stage 3
    with pytest.raises(TrainConfigError, match="Stage3Trainer"):
        Trainer(_cfg(datasets, tmp_path / "a"), tmp_path / "a", _quiet())
    # no speech output: named, with the way out
    cfg = compose(
        ["experiment=ellsa", "size=tiny", "train=tiny_stage3", f"train.data=[{datasets[0]}]"]
    )
    with pytest.raises(TrainConfigError, match="speech_output=embedded"):
        Stage3Trainer(cfg, tmp_path / "b", _quiet()).setup()
    # data that speaks no answer
    with pytest.raises(Stage3Error, match="speaks an answer"):
        Stage3Trainer(
            _cfg(
                datasets,
                tmp_path / "c",
                "train.tasks={speech_manipulation: 1.0}",
                "train.val_data=[]",
            ),
            tmp_path / "c",
            _quiet(),
        ).setup()
    assert not (tmp_path / "c" / "checkpoints").exists()


def test_train_expert_keys_are_checked() -> None:
    base = {"stage": 1, "trainable": ["base"]}
    assert Recipe.from_config({**base, "expert": "speech"}).expert == "speech"
    with pytest.raises(TrainConfigError, match="did you mean 'speech'"):
        Recipe.from_config({**base, "expert": "speach"})
    with pytest.raises(TrainConfigError, match="stage 1 only"):
        Recipe.from_config({**base, "stage": 2, "expert": "action"})
    with pytest.raises(TrainConfigError, match="stages are 1, 2 and 3"):
        Recipe.from_config({**base, "stage": 4})
    # composed in code with the joined experiment: the way out is named
    cfg = compose(["experiment=ellsa", "size=tiny", "train=small_stage1", "train.expert=action"])
    with pytest.raises(TrainConfigError, match="experiment=action_alone"):
        train_command(cfg, _quiet())


def test_train_expert_builds_the_single_expert_experiment(datasets, tmp_path, capsys) -> None:
    out = tmp_path / "alone"
    code = main(
        [
            "train",
            "experiment=ellsa",
            "size=tiny",
            "train=small_stage1",
            "train.expert=speech",
            "train.episodes=2",
            "train.val_episodes=0",
            "train.val_every=0",
            "train.batch_size=2",
            "train.micro_batch_size=2",
            "train.max_steps=1",
            "train.progress=false",
            "train.threads=1",
            f"out={out}",
        ]
    )
    assert code == 0, capsys.readouterr().err[-3000:]
    config = yaml.safe_load((out / "config.yaml").read_text())
    assert config["name"] == "speech_alone" and config["model"]["experts"] == ["speech"]
    assert config["train"]["tasks"] == {"asr": 1.0, "spoken_qa": 1.0}
    from safetensors import safe_open

    with safe_open(str(out / "checkpoints" / "1" / "model.safetensors"), "pt") as f:
        keys = list(f.keys())
    assert keys and not any(k.startswith("experts.action.") for k in keys)


def test_tensorboard_is_optional(datasets, tmp_path, monkeypatch) -> None:
    out = tmp_path / "tb"
    extra = ("train.max_steps=2", "train.val_every=0", "train.tensorboard=true")
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
        with pytest.raises(TrainConfigError, match=r"pip install 'sa-moe\[tensorboard\]'"):
            Stage3Trainer(_cfg(datasets, out, *extra), out, _quiet()).setup()
        assert not (out / "checkpoints").exists()
        pytest.skip("tensorboard is not installed: only its clear error was checked")
    _run(datasets, out, *extra)
    events = list((out / "tensorboard").glob("events.out.tfevents.*"))
    assert len(events) == 1 and events[0].stat().st_size > 0
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(out / "tensorboard"))
    acc.Reload()
    losses = [e.value for e in acc.Scalars("loss")]
    want = [m["loss"] for m in _lines(out) if "loss" in m]
    assert losses == pytest.approx(want, rel=1e-6)
