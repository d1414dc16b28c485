import json

import pytest

from sa_moe.train.curves import read_curves, summarise, write_curves


def _run(tmp_path, name, lines):
    run = tmp_path / name
    run.mkdir()
    (run / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    return run


def test_curves_of_a_run_windows_and_validation(tmp_path):
    lines = [{"step": 0, "val/loss": 8.0, "val/loss/action": 9.0}]
    lines += [{"step": s, "loss": float(s), "loss/speech": 1.0, "lr": 1e-3} for s in range(1, 8)]
    lines[4]["val/loss"] = 5.0  # step 4
    lines.append({"step": 8, "loss": 8.0, "val/loss": 6.0, "tokens_per_s": 10.0})
    curves = read_curves(_run(tmp_path, "a", lines))
    assert set(curves) == {"loss", "loss/speech", "val/loss", "val/loss/action"}  # losses only
    assert curves["val/loss"] == [(0, 8.0), (4, 5.0), (8, 6.0)]
    doc = summarise(curves, window=3)
    # steps 1-3, 4-6, 7-8: means at each window's last step
    assert doc["series"]["loss"] == [[3, 2.0], [6, 5.0], [8, 7.5]]
    assert doc["series"]["val/loss"] == [[0, 8.0], [4, 5.0], [8, 6.0]]  # validation whole
    assert doc["val_loss"] == {"first": [0, 8.0], "best": [4, 5.0], "last": [8, 6.0]}
    assert doc["steps"] == 8


def test_write_curves_skips_runs_without_metrics_and_refuses_a_broken_line(tmp_path):
    a = _run(tmp_path, "a", [{"step": 1, "loss": 2.0}, {"step": 2, "loss": 1.0, "val/loss": 1.5}])
    written = write_curves({"stage2": a, "stage3": tmp_path / "missing"}, tmp_path)
    assert [p.name for p in written] == ["learning_curves.json", "learning_curves.png"]
    doc = json.loads(written[0].read_text())
    assert doc["format"] == "sa-moe.learning-curves/1" and list(doc["runs"]) == ["stage2"]
    assert written[1].read_bytes()[:4] == b"\x89PNG"
    assert write_curves({"stage1": tmp_path / "missing"}, tmp_path / "x") == []
    (a / "metrics.jsonl").write_text('{"step": 1, "loss": 2.0}\n{"step": 2, "lo\n')
    with pytest.raises(ValueError, match=r"metrics.jsonl:2 is not a JSON metrics line"):
        read_curves(a)
