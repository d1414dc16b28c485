"""The tiny trainer end to end: 50 steps lower the losses; a SIGKILLed run resumes exactly; a
corrupt checkpoint is skipped; a changed config is refused naming the keys."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from rich.console import Console

from sa_moe.conf import compose
from sa_moe.data.generate import generate, make_plan
from sa_moe.train import CheckpointWarning, ResumeConfigError, Trainer

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]
TASKS = {"asr": 1.0, "spoken_qa": 1.0, "speech_manipulation": 1.0}

#: the tiny stage-2 recipe on the 6 + 3 episodes below (torch 2.13 CPU, fp32, 1 thread); they
#: change when a model, tokenizer, task generator, layout or the trainer's order changes
FIRST_LOSS, LAST_LOSS = 8.251007, 1.281238  # steps 1 and 50
VAL_BEFORE, VAL_AFTER = 8.252227, 2.090529  # val/loss at steps 0 and 50


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> tuple[Path, Path]:
    """6 training episodes (2 per task) and 3 validation episodes, generated once."""
    root = tmp_path_factory.mktemp("train_data")
    train = generate(root / "train", make_plan(TASKS, "train", 6), workers=1, progress=False)
    val = generate(root / "val", make_plan(TASKS, "validation", 3), workers=1, progress=False)
    return train, val


def _overrides(data: tuple[Path, Path], out: Path, *extra: str) -> list[str]:
    return [
        "experiment=ellsa",
        "train=tiny",
        f"train.data=[{data[0]}]",
        f"train.val_data=[{data[1]}]",
        "train.progress=false",
        "train.threads=1",
        f"out={out}",
        *extra,
    ]


def _run(data, out: Path, *extra: str) -> Trainer:
    cfg = compose(_overrides(data, out, *extra))
    trainer = Trainer(cfg, out, Console(file=open(os.devnull, "w"))).setup()  # noqa: SIM115
    trainer.train()
    return trainer


def _losses(out: Path) -> dict[int, float]:
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if x]
    return {m["step"]: m["loss"] for m in lines if "loss" in m}


def test_tiny_stage2_lowers_training_and_validation_loss(datasets, tmp_path) -> None:
    t0 = time.perf_counter()
    trainer = _run(datasets, tmp_path / "run", "train.val_every=25", "train.save_every=50")
    seconds = time.perf_counter() - t0
    hist = trainer.history
    steps = [m for m in hist if "loss" in m]
    assert [m["step"] for m in steps] == list(range(1, 51))
    val = {m["step"]: m["val/loss"] for m in hist if "val/loss" in m}
    assert sorted(val) == [0, 25, 50]
    first, last = steps[0]["loss"], steps[-1]["loss"]
    per_step = sum(m["seconds"] for m in steps) / len(steps)
    tps = sum(m["tokens"] for m in steps) / sum(m["seconds"] for m in steps)
    print(
        f"\ntiny stage 2: loss {first:.6f} -> {last:.6f}, val {val[0]:.6f} -> {val[50]:.6f}; "
        f"{per_step:.3f} s/step, {tps:.0f} tokens/s, {seconds:.1f} s in all"
    )
    for key in ("lr", "tokens_per_s", "loss/speech", "loss/action", "grad_norm"):
        assert key in steps[-1]
    assert any(k.startswith("loss/") and k[5:] in TASKS for k in steps[-1])
    assert first == pytest.approx(FIRST_LOSS, rel=1e-4)
    assert last == pytest.approx(LAST_LOSS, rel=1e-3)
    assert val[0] == pytest.approx(VAL_BEFORE, rel=1e-4)
    assert val[50] == pytest.approx(VAL_AFTER, rel=1e-3)
    assert last < first - 2.0 and val[50] < val[0] - 1.0


#: the run the resume tests compare with: 8 steps, a checkpoint every 2, 3 kept
SHORT = ("train.max_steps=8", "train.save_every=2", "train.keep=3", "train.val_every=4")


@pytest.fixture(scope="module")
def reference(datasets, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference") / "run"
    _run(datasets, out, *SHORT)
    return out


def test_checkpoints_layout_and_keep(reference) -> None:
    root = reference / "checkpoints"
    assert sorted(p.name for p in root.iterdir()) == ["4", "6", "8", "last"]
    assert (root / "last").read_text().strip() == "8"
    assert sorted(p.name for p in (root / "8").iterdir()) == [
        "config.yaml",
        "manifest.json",
        "model.safetensors",
        "optimizer.safetensors",
        "rng.safetensors",
        "state.json",
    ]
    state = json.loads((root / "8" / "state.json").read_text())
    assert state["data"]["epoch"] == 2 and state["data"]["offset"] == 2  # 3 steps per epoch
    assert (reference / "config.yaml").read_text() == (root / "8" / "config.yaml").read_text()


def test_sigkilled_run_resumes_to_the_same_losses(datasets, reference, tmp_path) -> None:
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "sa_moe.cli", "train", *_overrides(datasets, out, *SHORT)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    killed_at = None
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            metrics = out / "metrics.jsonl"
            if (out / "checkpoints" / "2" / "manifest.json").is_file() and metrics.is_file():
                steps = _losses(out)
                if steps and max(steps) >= 3:  # a later step is running now
                    proc.send_signal(signal.SIGKILL)
                    killed_at = max(steps)
                    break
            time.sleep(0.005)
    finally:
        if proc.poll() is None and killed_at is None:
            proc.kill()
        log = proc.communicate()[0].decode(errors="replace")
    assert killed_at is not None, f"the run ended before it could be killed:\n{log[-3000:]}"
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "checkpoints" / "8").exists()
    trainer = _run(datasets, out, *SHORT)
    assert trainer.resumed_from is not None and trainer.resumed_from.name in {"2", "4", "6"}
    want, got = _losses(reference), _losses(out)
    assert sorted(got) == list(range(1, 9))
    print(
        f"\nkilled while step {killed_at + 1} ran, resumed from {trainer.resumed_from.name}; "
        f"max |loss difference| {max(abs(got[s] - want[s]) for s in want):.2e}"
    )
    for step in want:
        assert abs(got[step] - want[step]) <= 1e-6, (step, got[step], want[step], killed_at)


def test_corrupt_last_checkpoint_is_skipped_with_a_warning(datasets, reference, tmp_path) -> None:
    out = tmp_path / "corrupt"
    shutil.copytree(reference, out)
    model = out / "checkpoints" / "8" / "model.safetensors"
    with open(model, "r+b") as f:
        f.truncate(model.stat().st_size // 2)
    with pytest.warns(CheckpointWarning, match=r"checkpoints/8 is skipped: model.safetensors has"):
        trainer = _run(datasets, out, *SHORT)
    assert trainer.resumed_from.name == "6"
    want, got = _losses(reference), _losses(out)
    assert all(abs(got[s] - want[s]) <= 1e-6 for s in want)
    assert not list((out / "checkpoints").glob("*.tmp"))


def test_changed_config_is_refused_naming_the_keys(datasets, reference, tmp_path) -> None:
    out = tmp_path / "changed"
    shutil.copytree(reference, out)
    cfg = compose(_overrides(datasets, out, *SHORT, "train.optimizer.lr=0.002", "seed=1"))
    with pytest.raises(ResumeConfigError) as info:
        Trainer(cfg, out, Console(file=open(os.devnull, "w"))).setup()  # noqa: SIM115
    msg = str(info.value)
    assert "differs in 2 key(s): seed: 0 -> 1; train.optimizer.lr: 0.001 -> 0.002" in msg
    assert "train.max_steps" in msg  # what may change
    # ... and the keys that may change do not stop a resume
    trainer = _run(datasets, out, *SHORT, "train.max_steps=9", "train.log_every=3")
    assert trainer.resumed_from.name == "8" and trainer.step == 9


def test_init_starts_a_later_stage_from_a_checkpoint(datasets, reference, tmp_path) -> None:
    from safetensors.torch import load_file

    from sa_moe.train.params import collect_parameters

    cfg = compose(
        _overrides(
            datasets,
            tmp_path / "next",
            f"train.init={reference}",
            "train.trainable=[lora,adapter]",
            "train.frozen=[base,embeddings,encoder]",
        )
    )
    trainer = Trainer(cfg, tmp_path / "next", Console(file=open(os.devnull, "w"))).setup()  # noqa: SIM115
    saved = load_file(str(reference / "checkpoints" / "8" / "model.safetensors"))
    every = {tp.name: tp for tp in collect_parameters(trainer.system)}
    base = [n for n in saved if every[n].kind == "base"]
    assert base and all(torch.equal(every[n].param.detach(), saved[n]) for n in base)
    assert not any(every[n].param.requires_grad for n in base)  # trained before, frozen now
    assert {tp.kind for tp in trainer.params} == {"lora", "adapter"}
