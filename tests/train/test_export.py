"""``sa-moe export``: a checkpoint of the real trainer becomes Hugging Face experts (LoRA merged)
plus its parts, that plain ``transformers`` loads alone and ``checkpoint=DIR`` loads back."""

from __future__ import annotations

import json
import os
import pickle
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from rich.console import Console

from sa_moe.checkpoints import (
    EXPORT_FILE,
    MODEL_PARTS,
    build_with_checkpoint,
    file_problems,
    resolve_checkpoint,
)
from sa_moe.conf import compose
from sa_moe.data.generate import generate, make_plan
from sa_moe.train import Trainer
from sa_moe.train.export import ExportResult, export_checkpoint, load_exported_expert

torch.set_num_threads(1)
ATOL = 1e-5  # fp32
#: one episode per task: asr (speech-only mode) and speech_manipulation (every expert)
TASKS = {"asr": 1.0, "speech_manipulation": 1.0}


@dataclass
class Trained:
    """A tiny training run of 3 steps (checkpoints 2 and 3) and the trainer that made it."""

    data: Path
    out: Path
    trainer: Trainer


_MEMO: dict[str, object] = {}


def trained_run(tmp_path_factory: pytest.TempPathFactory) -> Trained:
    """The real trainer, 3 steps of the tiny recipe on 2 generated episodes (once a session)."""
    if "run" not in _MEMO:
        root = tmp_path_factory.mktemp("export_run")
        data = generate(root / "data", make_plan(TASKS, "train", 2), workers=1, progress=False)
        out = root / "run"
        cfg = compose(
            [
                "experiment=ellsa",
                "train=tiny",
                f"train.data=[{data}]",
                "train.tasks={asr: 1.0, spoken_qa: 0, speech_manipulation: 1.0}",
                "train.max_steps=3",
                "train.save_every=2",
                "train.val_every=0",
                "train.progress=false",
                "train.threads=1",
                f"out={out}",
            ]
        )
        trainer = Trainer(cfg, out, Console(file=open(os.devnull, "w"))).setup()  # noqa: SIM115
        trainer.train()
        for m in (trainer.system.model, *trainer.system.encoders.values()):
            m.eval()
        _MEMO["run"] = Trained(Path(data), out, trainer)
    return _MEMO["run"]  # type: ignore[return-value]


def exported(tmp_path_factory: pytest.TempPathFactory) -> ExportResult:
    """The export of ``trained_run``'s last checkpoint (once a session)."""
    if "export" not in _MEMO:
        run = trained_run(tmp_path_factory)
        _MEMO["export"] = export_checkpoint(run.out, tmp_path_factory.mktemp("export") / "ellsa")
    return _MEMO["export"]  # type: ignore[return-value]


@pytest.fixture(scope="session")
def trained(tmp_path_factory) -> Trained:
    return trained_run(tmp_path_factory)


@pytest.fixture(scope="session")
def export(tmp_path_factory) -> ExportResult:
    return exported(tmp_path_factory)


def test_export_layout_has_no_pickle_and_matches_its_manifest(export) -> None:
    out = export.out
    files = sorted(str(f.relative_to(out)) for f in out.rglob("*") if f.is_file())
    print(
        f"\nexport in {export.seconds:.2f} s, {export.bytes / 1e6:.2f} MB: "
        + ", ".join(f"{f} {(out / f).stat().st_size / 1e6:.3f} MB" for f in files)
    )
    for name in ("speech", "action"):
        for f in ("config.json", "model.safetensors", "generation_config.json"):
            assert f"experts/{name}/{f}" in files
    assert "experts/speech/tokenizer.json" in files  # the speech expert has a tokenizer
    assert {"export.json", "config.yaml", "paths.yaml"} <= set(files)
    assert "parts/encoders.speech.safetensors" in files  # the (frozen) speech encoder
    assert "parts/encoders.speech_frontend.safetensors" in files  # the adapter
    allowed = (".safetensors", ".json", ".yaml", ".jinja", ".txt")
    assert all(f.endswith(allowed) for f in files), files
    for f in files:  # no pickle (protocol 2+ opcode) and no torch.save zip inside any file
        head = (out / f).read_bytes()[:4]
        assert not head.startswith((b"\x80\x02", b"\x80\x03", b"\x80\x04", b"\x80\x05", b"PK"))
    doc = json.loads((out / EXPORT_FILE).read_text())
    assert doc["format"] == "sa-moe.export/1" and doc["step"] == 3
    assert set(doc["files"]) == set(files) - {EXPORT_FILE}
    assert file_problems(out, doc["files"]) == []
    assert doc["lora"]["speech"]["merged_layers"] == 6  # q, k, v of 2 layers
    assert doc["parts"]["encoders.speech_frontend"]["skip"] == ["encoder"]
    paths = (out / "paths.yaml").read_text()
    assert f'speech_llm: "{out.resolve() / "experts" / "speech"}"' in paths


def test_exported_expert_alone_gives_the_samoe_single_expert_logits(trained, export) -> None:
    model = trained.trainer.system.model
    worst = {}
    for e, (name, expert) in enumerate(trained.trainer.system.experts.items()):
        hf = load_exported_expert(export.experts[name])  # plain transformers, no sa-moe code
        assert not any("lora" in k for k in hf.state_dict())
        g = torch.Generator().manual_seed(e)
        ids = torch.randint(0, expert.vocab_size, (2, 24), generator=g)
        ids[:, 5:9] = torch.tensor(sorted(set(expert.added_tokens.values()))[:4])  # added rows
        with torch.no_grad():
            samoe = model(ids, torch.full_like(ids, e)).logits[e].view(2, 24, -1)
            alone = hf(input_ids=ids).logits
        assert alone.shape == samoe.shape
        worst[name] = float((alone - samoe).abs().max())
        torch.testing.assert_close(alone, samoe, atol=ATOL, rtol=0)
    print(f"\nmax |HF alone - SA-MoE single-expert logits|: {worst}")


def _mixed_logits(system, episode) -> tuple[list[torch.Tensor], torch.Tensor]:
    from sa_moe.data.timeline import training_example

    ex = training_example(episode, system)  # no cache: the encoder runs on the audio
    batch = system.sequence_builder(mode=ex.meta["mode"]).build([ex.encode(system)])
    out = system.model(**batch.model_inputs())
    return out.logits, batch.expert_ids


def test_export_loads_back_through_the_build_with_the_trained_logits(
    trained, export, monkeypatch
) -> None:
    from sa_moe.data.lerobot import LeRobotDataset

    def refuse(*args, **kwargs):
        raise AssertionError("loading a checkpoint must not unpickle anything")

    cfg = compose(["experiment=ellsa", f"checkpoint={export.out}"])
    monkeypatch.setattr(torch, "load", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    t0 = time.perf_counter()
    ref = resolve_checkpoint(cfg)
    assert ref is not None and ref.kind == "export"
    system = build_with_checkpoint(cfg, ref, parts=MODEL_PARTS)
    seconds = time.perf_counter() - t0
    monkeypatch.undo()
    for m in (system.model, *system.encoders.values()):
        m.eval()
    ds = LeRobotDataset(trained.data)
    index = next(
        int(r["episode_index"])
        for r in ds.episodes_table()
        if r["meta"].get("task") == "speech_manipulation"
    )
    episode = ds.episode(index)
    with torch.no_grad():
        want, route = _mixed_logits(trained.trainer.system, episode)
        got, route_b = _mixed_logits(system, episode)
    assert torch.equal(route, route_b)
    assert all(int((route == e).sum()) > 0 for e in range(2))  # both experts in one sequence
    diff = max(float((a - b).abs().max()) for a, b in zip(got, want, strict=True))
    print(f"\nexport loaded back in {seconds:.2f} s; mixed sequence of {route.shape[1]} tokens: "
          f"max |logit difference| {diff:.2e}")  # fmt: skip
    for a, b in zip(got, want, strict=True):
        torch.testing.assert_close(a, b, atol=ATOL, rtol=0)


def test_export_command_line(trained, tmp_path) -> None:
    from sa_moe.cli import main

    out = tmp_path / "cli_export"
    assert main(["export", str(trained.out / "checkpoints" / "2"), f"out={out}"]) == 0
    doc = json.loads((out / EXPORT_FILE).read_text())
    assert doc["step"] == 2 and doc["source"]["kind"] == "train"
    # an existing export is not written over
    assert main(["export", str(trained.out), f"out={out}"]) == 1
