"""``sa-moe train -m experiment=a,b``: each job trains on the same data with the same budget into
its own Hydra job directory (its metrics, config and checkpoints); a shared ``out=`` is refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml

from sa_moe.cli import main
from sa_moe.data.generate import generate, make_plan

torch.set_num_threads(1)
TASKS = {"asr": 1.0, "spoken_qa": 1.0, "speech_manipulation": 1.0}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("sweep_data")
    return generate(root / "train", make_plan(TASKS, "train", 4), workers=1, progress=False)


def _sweep(dataset: Path, *extra: str) -> int:
    """``sa-moe train -m ...`` in this process (Hydra's basic launcher runs the jobs in turn)."""
    argv = [
        "train",
        "-m",
        "experiment=ellsa,ellsa_sva",
        "train=tiny",
        f"train.data=[{dataset}]",
        "train.val_data=[]",
        "train.val_every=0",
        "train.max_steps=2",
        "train.batch_size=2",
        "train.progress=false",
        "train.threads=1",
        *extra,
    ]
    return main(argv)


def test_a_sweep_trains_each_experiment_into_its_own_job_directory(
    dataset, tmp_path, capsys
) -> None:
    sweep = tmp_path / "sweep"
    code = _sweep(dataset, f"hydra.sweep.dir={sweep}")
    assert code == 0, capsys.readouterr().err[-4000:]
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir())
    assert [p.name for p in jobs] == ["0", "1"]
    names = []
    for job in jobs:
        config = yaml.safe_load((job / "config.yaml").read_text())
        names.append(config["name"])
        assert config["out"] is None and config["train"]["data"] == [str(dataset)]
        lines = [json.loads(x) for x in (job / "metrics.jsonl").read_text().splitlines()]
        assert [m["step"] for m in lines] == [1, 2]
        assert (job / "checkpoints" / "last").read_text().strip() == "2"
        state = json.loads((job / "checkpoints" / "2" / "state.json").read_text())
        assert state["data"]["fingerprint"]["train"][0]["path"] == str(dataset)  # the same data
    assert names == ["ellsa", "ellsa_sva"]


def test_a_shared_out_under_a_sweep_is_refused(dataset, tmp_path, capsys) -> None:
    code = _sweep(dataset, f"out={tmp_path / 'shared'}", f"hydra.sweep.dir={tmp_path / 's'}")
    assert code == 1
    err = capsys.readouterr().err
    assert err.count("under -m: every job of the sweep would train into it") == 2  # each job
    assert not (tmp_path / "shared").exists()
