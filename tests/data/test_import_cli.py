"""``sa-moe data import``: a foreign LeRobot dataset (written in the test by pyarrow + av) through
the command line, with the experiment's FAST range check."""

from __future__ import annotations

from sa_moe.cli import main
from sa_moe.data import lerobot

from .test_lerobot import foreign_v30  # noqa: F401 (the fixture: a hand-written v3.0 dataset)


def test_import_refuses_out_of_range_actions_then_reports_them(foreign_v30, tmp_path, capsys):  # noqa: F811
    src_path, _ = foreign_v30
    out = tmp_path / "imported"
    assert main(["data", "import", str(src_path), f"out={out}"]) == 1
    err = capsys.readouterr().err
    assert "ActionRangeError" in err and "outside" in err and "out_of_range=report" in err
    assert not (out / "meta" / "info.json").exists()  # nothing written before the check
    assert main(["data", "import", str(src_path), f"out={out}", "data.out_of_range=report",
                 "split=validation"]) == 0  # fmt: skip
    ds = lerobot.LeRobotDataset(out)
    src = lerobot.LeRobotDataset(src_path)
    assert ds.num_episodes == src.num_episodes
    ep = ds.episode(0)
    assert ep.task == "speech_manipulation" and ep.split == "validation"
    assert ep.speech[0].kind == "instruction" and ep.speech[0].text == ep.instruction
    assert not ep.acting[: int(ep.speech[0].end * ep.fps)].any()  # held while it is spoken
    manifest = ds.info["sa_moe"]["manifest"]
    assert "out_of_range" in str(manifest)
    out_text = capsys.readouterr().out
    assert "speech_manipulation/validation" in out_text
