"""Two gloo processes on CPU give the one-process losses for the same global batch: DDP through
``torchrun -m sa_moe.cli train``, FSDP2 spawned here (every LoRA tensor gets a gradient, and a DCP
checkpoint resumes across the two processes to the same losses).

The recipe is the paper's stage-2 kinds (adapter, LoRA, the added token rows; base, embeddings and
encoder frozen) on the tiny experts, with every dropout off so that a loss is a function of the
weights and the batch only. Measured (torch 2.13 CPU, 1 thread): DDP and FSDP2 agree with each
other bit for bit, and with one process to 2.1e-7 in the losses (near 8) and 4.8e-7 in the
gradient norms (near 4): fp32 sums in another order.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from rich.console import Console

from sa_moe.conf import compose
from sa_moe.data.generate import generate, make_plan
from sa_moe.train import Trainer

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]
TASKS = {"asr": 1.0, "spoken_qa": 1.0, "speech_manipulation": 1.0}
#: |distributed - one process| per loss and gradient norm: measured 2.1e-7 and 4.8e-7
TOLERANCE = 1e-6
#: 3 steps of a global batch of 4 (2 per rank) in micro-batches of 2; checkpoints at 2 and 3
RUN = (
    "experiment=ellsa",
    "train=tiny",
    "train.progress=false",
    "train.threads=1",
    "train.max_steps=3",
    "train.batch_size=4",
    "train.micro_batch_size=2",
    "train.val_every=3",
    "train.save_every=2",
    "train.trainable=[adapter,lora,new_token_rows]",
    "train.frozen=[encoder,base,embeddings]",
    "experts.speech.lora.dropout=0",
    "experts.action.lora.dropout=0",
    "size.models.univla_libero.attention_dropout=0",  # tiny.yaml sets it; kept explicit
)


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> tuple[Path, Path]:
    """4 training episodes and 2 validation episodes, generated once."""
    root = tmp_path_factory.mktemp("dist_data")
    train = generate(root / "train", make_plan(TASKS, "train", 4), workers=1, progress=False)
    val = generate(root / "val", make_plan(TASKS, "validation", 2), workers=1, progress=False)
    return train, val


def _overrides(data: tuple[Path, Path], out: Path, *extra: str) -> list[str]:
    return [*RUN, f"train.data=[{data[0]}]", f"train.val_data=[{data[1]}]", f"out={out}", *extra]


def _metrics(out: Path) -> dict[int, dict]:
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if x]
    return {m["step"]: m for m in lines}


@pytest.fixture(scope="module")
def reference(datasets, tmp_path_factory) -> dict[int, dict]:
    """The one-process run the distributed ones must match."""
    out = tmp_path_factory.mktemp("dist_reference") / "run"
    cfg = compose(_overrides(datasets, out))
    Trainer(cfg, out, Console(quiet=True)).setup().train()
    return _metrics(out)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _assert_same_losses(got: dict[int, dict], want: dict[int, dict]) -> float:
    assert sorted(got) == sorted(want) == [0, 1, 2, 3]  # one line per step: rank 0 logs alone
    worst = 0.0
    for step, m in want.items():
        for key in ("loss", "val/loss", "loss/speech", "loss/action", "grad_norm"):
            if key in m:
                diff = abs(got[step][key] - m[key])
                worst = max(worst, diff)
                assert diff <= TOLERANCE, (step, key, got[step][key], m[key])
    return worst


def test_ddp_under_torchrun_gives_the_one_process_losses(datasets, reference, tmp_path) -> None:
    out = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node=2",
        f"--master_port={_free_port()}",
        "-m",
        "sa_moe.cli",
        "train",
        *_overrides(datasets, out, "train.strategy=ddp"),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=400)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert "distributed: DDP over 2 processes (gloo)" in log
    assert log.count("done: step 3") == 1  # printed by rank 0 only
    worst = _assert_same_losses(_metrics(out), reference)
    print(f"\nDDP, 2 gloo processes: max |loss - one process| {worst:.1e}")
    step = out / "checkpoints" / "3"
    names = {p.name for p in step.iterdir()}
    assert {"model.safetensors", "optimizer.safetensors", "rng.safetensors"} <= names
    assert {"rng.rank1.safetensors", "rng.rank1.json"} <= names  # each rank's RNG states
    assert json.loads((step / "state.json").read_text())["distributed"] == {
        "strategy": "ddp",
        "world": 2,
    }


def _fsdp_worker(rank: int, world: int, port: int, data: list[str], out: str, result: str) -> None:
    """One FSDP2 rank: 3 steps recording which LoRA tensors got a gradient, then a resume from
    the checkpoint of step 2 in a copy of the run."""
    import faulthandler

    faulthandler.dump_traceback_later(300, exit=True)  # a deadlock fails the test, not CI
    torch.set_num_threads(1)
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    from sa_moe.train.distributed import DistEnv, DistributedTrainer, process_group

    env = DistEnv(rank, world, rank)
    datasets = (Path(data[0]), Path(data[1]))
    with process_group(env, "cpu"):
        cfg = compose(_overrides(datasets, Path(out), "train.strategy=fsdp"))
        trainer = DistributedTrainer(cfg, out, Console(quiet=True), env=env).setup()
        nonzero: list[dict[str, bool]] = []
        step = trainer.optimizer.step

        def recording_step(*args, **kwargs):
            seen = {}
            for tp in trainer.params:
                if tp.kind == "lora":
                    g = tp.param.grad
                    whole = g.full_tensor() if g is not None else None  # collective
                    seen[tp.name] = whole is not None and bool(whole.abs().sum() > 0)
            nonzero.append(seen)
            return step(*args, **kwargs)

        trainer.optimizer.step = recording_step
        trainer.train()
        layers = sum(len(e.layers) for e in trainer.system.model.experts)
        sharded = type(trainer.params[0].param).__name__
        again = Path(out).with_name("resumed")
        if rank == 0:  # the run killed after the checkpoint of step 2
            shutil.copytree(out, again)
            shutil.rmtree(again / "checkpoints" / "3")
            (again / "checkpoints" / "last").write_text("2\n")
        torch.distributed.barrier()
        cfg = compose(_overrides(datasets, again, "train.strategy=fsdp"))
        resumed = DistributedTrainer(cfg, again, Console(quiet=True), env=env).setup()
        resumed.train()
        if rank == 0:
            doc = {
                "nonzero": nonzero,
                "units": len(trainer._layers),
                "layers": layers,
                "param_type": sharded,
                "resumed_from": str(resumed.resumed_from),
            }
            Path(result).write_text(json.dumps(doc))


def test_fsdp2_losses_lora_gradients_and_dcp_resume(datasets, reference, tmp_path) -> None:
    import torch.multiprocessing as mp

    out, result = tmp_path / "fsdp", tmp_path / "result.json"
    data = [str(datasets[0]), str(datasets[1])]
    mp.spawn(_fsdp_worker, args=(2, _free_port(), data, str(out), str(result)), nprocs=2)
    doc = json.loads(result.read_text())
    assert doc["param_type"] == "DTensor" and doc["units"] == doc["layers"] == 4
    worst = _assert_same_losses(_metrics(out), reference)
    print(f"\nFSDP2, 2 gloo processes: max |loss - one process| {worst:.1e}")
    first, second = doc["nonzero"][0], doc["nonzero"][1]
    assert len(first) == 24  # q, k, v x A, B x 2 layers x 2 experts
    # step 1: B starts at zero, so A's gradient is exactly zero; B's is not
    assert all(v for k, v in first.items() if "lora_B" in k)
    missing = [k for k, v in second.items() if not v]
    assert not missing, f"LoRA tensors without a gradient after one step: {missing}"
    step = out / "checkpoints" / "3"
    assert (step / "dcp" / ".metadata").is_file() and (step / "model.safetensors").is_file()
    manifest = json.loads((step / "manifest.json").read_text())
    assert {"dcp/.metadata", "dcp/__0_0.distcp", "dcp/__1_0.distcp"} <= set(manifest["files"])
    # new_token_rows: the DCP holds the added rows of each embedding/head and of their AdamW
    # moments, never the whole matrices (a paper-size checkpoint would hold 128k-row ones)
    from torch.distributed.checkpoint import FileSystemReader

    meta = FileSystemReader(str(step / "dcp")).read_metadata().state_dict_metadata
    state = json.loads((step / "state.json").read_text())
    rows = {n: len(r) for n, r in state["rows"].items()}
    assert len(rows) == 4  # embed + head of 2 experts
    cut = {k: tuple(v.size) for k, v in meta.items() if k.startswith("rows.")}
    assert len(cut) == 3 * len(rows)  # the weight, exp_avg, exp_avg_sq of each
    for k, size in cut.items():
        assert size[0] in rows.values() and size[0] < 64, (k, size)
    big = [k for k, v in meta.items() if hasattr(v, "size") and len(v.size) and v.size[0] >= 2048]
    assert not big, big
    # the copy resumed from the DCP checkpoint of step 2 and logged the same steps
    again = tmp_path / "resumed"
    assert doc["resumed_from"].endswith("checkpoints/2")
    got, want = _metrics(again), _metrics(out)
    assert sorted(got) == [0, 1, 2, 3]
    assert got[3]["loss"] == want[3]["loss"] and got[3]["val/loss"] == want[3]["val/loss"]


def test_a_dcp_checkpoint_is_refused_by_one_process(datasets, tmp_path) -> None:
    from sa_moe.train.checkpoint import CheckpointError, load_checkpoint

    step = tmp_path / "7"
    (step / "dcp").mkdir(parents=True)
    (step / "state.json").write_text(json.dumps({"step": 7}))
    with pytest.raises(CheckpointError, match=r"written by FSDP .* train.strategy=fsdp"):
        load_checkpoint(step, [], None)


def test_the_environment_of_torchrun_is_read() -> None:
    from sa_moe.train.distributed import DistEnv, DistributedError

    assert DistEnv.from_environ({}) is None
    assert DistEnv.from_environ({"RANK": "0", "WORLD_SIZE": "1"}) is None  # one process
    assert DistEnv.from_environ({"SLURM_NTASKS": "8", "SLURM_PROCID": "0"}) is None  # not submitit
    env = DistEnv.from_environ({"RANK": "3", "WORLD_SIZE": "4", "LOCAL_RANK": "1"})
    assert env == DistEnv(3, 4, 1)
    with pytest.raises(DistributedError, match="RANK=5 outside WORLD_SIZE=4"):
        DistEnv.from_environ({"RANK": "5", "WORLD_SIZE": "4"})
