"""``checkpoint=auto|none|DIR``: a run with the trained weights, and the refusals (a config that
names code, another experiment/size/vocabulary, a corrupt file, a DCP directory)."""

from __future__ import annotations

import json
import os
import shutil
import warnings
from pathlib import Path

import pytest
import torch
import yaml
from rich.console import Console
from safetensors.torch import load_file

import sa_moe.checkpoints as checkpoints
from sa_moe.checkpoints import (
    CheckpointMismatchError,
    CorruptCheckpointError,
    UntrustedCheckpointError,
    build_with_checkpoint,
    open_checkpoint,
    resolve_checkpoint,
    sha256,
)
from sa_moe.conf import compose
from sa_moe.train.params import collect_parameters

from .test_export import Trained, exported, trained_run

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def trained(tmp_path_factory) -> Trained:
    """The run of ``test_export`` (made once a session, whichever module asks first)."""
    return trained_run(tmp_path_factory)


@pytest.fixture(scope="session")
def export(tmp_path_factory):
    """Its export (likewise shared)."""
    return exported(tmp_path_factory)


def _rewrite_manifest(step: Path) -> None:
    """Make the manifest match the files again (what someone who edits a checkpoint does)."""
    doc = json.loads((step / "manifest.json").read_text())
    for name in doc["files"]:
        f = step / name
        doc["files"][name] = {"bytes": f.stat().st_size, "sha256": sha256(f)}
    (step / "manifest.json").write_text(json.dumps(doc))


def _copy_step(trained, tmp_path: Path, step: int = 3) -> Path:
    dst = tmp_path / "ckpt" / str(step)
    shutil.copytree(trained.out / "checkpoints" / str(step), dst)
    return dst


def _edit_config(step: Path, edit) -> None:
    config = yaml.safe_load((step / "config.yaml").read_text())
    edit(config)
    (step / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    _rewrite_manifest(step)


def test_run_loads_the_trained_weights(trained, tmp_path, monkeypatch) -> None:
    from sa_moe.commands.run import run_command

    built = {}
    real = checkpoints.build_with_checkpoint

    def spy(cfg, ref, **kwargs):
        built["system"], built["ref"] = real(cfg, ref, **kwargs), ref
        return built["system"]

    monkeypatch.setattr(checkpoints, "build_with_checkpoint", spy)
    cfg = compose(
        [
            "experiment=ellsa",
            f"checkpoint={trained.out}",
            "run.seconds=2",
            "run.progress=false",
            "run.threads=1",
            f"out={tmp_path / 'run'}",
        ]
    )
    result = run_command(cfg, Console(file=open(os.devnull, "w")))  # noqa: SIM115
    assert (tmp_path / "run" / "episode.json").is_file() and result["record"].blocks
    ref = built["ref"]
    assert ref.kind == "train" and ref.step == 3 and ref.path.name == "3"  # `last` followed
    saved = load_file(str(trained.out / "checkpoints" / "3" / "model.safetensors"))
    params = {tp.name: tp.param for tp in collect_parameters(built["system"])}
    assert any("lora_A" in n for n in saved)  # LoRA injected from the checkpoint's config
    assert set(saved) <= set(params)
    for name, t in saved.items():
        assert torch.equal(params[name].detach(), t), name
    # ... and these are the weights the trainer ended with
    trainer = {tp.name: tp.param for tp in trained.trainer.params}
    assert all(torch.equal(trainer[n].detach(), t) for n, t in saved.items())


def test_auto_takes_the_shipped_checkpoint_or_says_there_is_none() -> None:
    from sa_moe.checkpoints import shipped_checkpoint

    told: list[str] = []
    shipped = shipped_checkpoint("ellsa", "tiny")
    assert shipped is not None and shipped.name == "ellsa-tiny"  # sa_moe/assets/checkpoints
    ref = resolve_checkpoint(compose(["experiment=ellsa"]), notice=told.append)
    assert ref is not None and ref.kind == "export" and ref.path == shipped and not told
    assert ref.config["speech_output"]["_plugin_"] == "embedded_units"  # it speaks, trained
    # an experiment no checkpoint ships for: the untrained model, with one notice line
    assert resolve_checkpoint(compose(["experiment=ellsa_sva"]), notice=told.append) is None
    assert len(told) == 1 and "\n" not in told[0]
    assert "no trained checkpoint ships for ellsa_sva at size=tiny" in told[0]
    assert resolve_checkpoint(compose(["experiment=ellsa", "checkpoint=none"]), told.append) is None
    assert len(told) == 1  # none: silently


def test_out_step_and_export_are_all_checkpoints(trained, export) -> None:
    by_out = open_checkpoint(trained.out)
    assert by_out.path == trained.out / "checkpoints" / "3" and by_out.kind == "train"
    assert open_checkpoint(trained.out / "checkpoints" / "2").step == 2
    ref = open_checkpoint(export.out)
    assert ref.kind == "export" and ref.step == 3 and ref.experiment == "ellsa"


@pytest.mark.parametrize(
    ("edit", "refused"),
    [
        (
            lambda c: c["encoders"]["speech"].update(_target_="os.system", command="true"),
            "encoders.speech._target_='os.system'",
        ),
        (
            lambda c: c["encoders"]["speech"].update(_plugin_="evil_encoder"),
            "encoders.speech._plugin_='evil_encoder' (no registered encoder",
        ),
        (
            lambda c: c["experts"]["speech"].update(_call_="save_pretrained"),
            "experts.speech._call_='save_pretrained'",
        ),
        (lambda c: c.update(seed="${oc.env:HOME}"), "seed='${oc.env:HOME}' (an interpolation"),
    ],
    ids=["target", "unknown_plugin", "call", "interpolation"],
)
def test_config_that_names_code_is_refused_by_name(trained, tmp_path, edit, refused) -> None:
    step = _copy_step(trained, tmp_path)
    _edit_config(step, edit)
    with pytest.raises(UntrustedCheckpointError) as info:
        open_checkpoint(step)
    assert refused in str(info.value)
    assert "read as data" in str(info.value)


def test_config_with_yaml_tags_is_refused(trained, tmp_path) -> None:
    step = _copy_step(trained, tmp_path)
    text = (step / "config.yaml").read_text()
    (step / "config.yaml").write_text(text + "x: !!python/object/apply:os.system [true]\n")
    _rewrite_manifest(step)
    with pytest.raises(UntrustedCheckpointError, match="not plain YAML data"):
        open_checkpoint(step)


@pytest.mark.parametrize(
    ("overrides", "names"),
    [
        (["experiment=ellsa_sva"], ["experiment 'ellsa'", "experiment 'ellsa_sva'"]),
        (["experiment=ellsa", "size=small"], ["size=tiny", "size=small"]),
        (
            ["experiment=ellsa", "size.vocab.image_offset=1100"],
            ["vocab.image_offset: 1024 -> 1100"],
        ),
    ],
    ids=["experiment", "size", "vocabulary"],
)
def test_mismatch_names_both_sides(trained, overrides, names) -> None:
    cfg = compose([*overrides, f"checkpoint={trained.out}"])
    with pytest.raises(CheckpointMismatchError) as info:
        resolve_checkpoint(cfg)
    for name in names:
        assert name in str(info.value)


def test_corrupt_checkpoint_is_refused_by_name(trained, tmp_path) -> None:
    out = tmp_path / "run"
    shutil.copytree(trained.out, out, ignore=shutil.ignore_patterns("data*"))
    model = out / "checkpoints" / "3" / "model.safetensors"
    with open(model, "r+b") as f:
        f.truncate(model.stat().st_size - 100)
    with pytest.raises(CorruptCheckpointError) as info:
        open_checkpoint(out)
    msg = str(info.value)
    assert "checkpoints/3 does not match its manifest.json: model.safetensors has" in msg
    assert f"pass checkpoint={out / 'checkpoints' / '2'}" in msg  # the newest one that verifies


def test_corrupt_export_is_refused_by_name(export, tmp_path) -> None:
    out = tmp_path / "export"
    shutil.copytree(export.out, out)
    f = out / "experts" / "speech" / "model.safetensors"
    data = bytearray(f.read_bytes())
    data[-10] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(CorruptCheckpointError, match="experts/speech/model.safetensors does not"):
        open_checkpoint(out)


def test_dcp_directory_needs_trust_and_the_runs_own_out(trained, tmp_path) -> None:
    import torch.distributed.checkpoint as dcp

    out = tmp_path / "train_out"
    step = out / "checkpoints" / "3"
    step.mkdir(parents=True)
    saved = load_file(str(trained.out / "checkpoints" / "3" / "model.safetensors"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no process group: DCP says it runs single-process
        dcp.save({f"model.{k}": v for k, v in saved.items()}, checkpoint_id=str(step))
    shutil.copy(trained.out / "checkpoints" / "3" / "config.yaml", out / "config.yaml")
    assert (step / ".metadata").is_file()
    base = ["experiment=ellsa", f"checkpoint={out}", "train.trust_dcp=true"]
    with pytest.raises(UntrustedCheckpointError, match="train.trust_dcp=true") as info:
        resolve_checkpoint(compose(base[:2]))
    assert "pickled" in str(info.value)
    with pytest.raises(UntrustedCheckpointError, match="outside this run's out="):
        resolve_checkpoint(compose([*base, f"out={tmp_path / 'elsewhere'}"]))
    cfg = compose([*base, f"out={out}"])
    ref = resolve_checkpoint(cfg)
    assert ref is not None and ref.kind == "dcp"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        system = build_with_checkpoint(cfg, ref, parts=checkpoints.MODEL_PARTS)
    params = {tp.name: tp.param for tp in collect_parameters(system)}
    assert all(torch.equal(params[n].detach(), t) for n, t in saved.items())
