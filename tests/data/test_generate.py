"""Generation: the mixture plan, determinism, resuming a killed run, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sa_moe.cli import main
from sa_moe.data import lerobot
from sa_moe.data.generate import GenerateError, _generate_one, generate, make_plan


def test_mixture_counts_and_interleaving():
    plan = make_plan({"speech_manipulation": 1.0, "barge_in": 2.0}, "train", 7)
    assert plan.counts == {"speech_manipulation": 2, "barge_in": 5}  # 2.33 / 4.67, largest rest
    assert plan.order == ["barge_in", "speech_manipulation", "barge_in", "barge_in", "barge_in",
                          "speech_manipulation", "barge_in"]  # fmt: skip
    seeds = [s for _, n, s in plan.assignments() if n == "barge_in"]
    assert seeds == list(range(1_000_000, 1_000_005))  # each task's seeds count from the start
    with pytest.raises(Exception, match="no task given"):
        make_plan({}, "train", 3)
    with pytest.raises(Exception, match="weights must be > 0"):
        make_plan({"asr": 0}, "train", 3)
    with pytest.raises(Exception, match="spoken_q"):  # the registry's unknown-name error
        make_plan({"spoken_q": 1}, "train", 3)
    with pytest.raises(Exception, match="past the split's range"):
        make_plan({"asr": 1}, "test", 10, seed_offset=99_995)


def _episodes(root):
    ds = lerobot.LeRobotDataset(root)
    return [ds.episode(i) for i in range(ds.num_episodes)]


def test_killed_generation_never_loads_and_resumes_to_the_same_dataset(tmp_path):
    plan = make_plan({"speech_manipulation": 1.0, "defective_instruction": 1.0}, "test", 4,
                     env="tabletop")  # fmt: skip
    fresh = generate(tmp_path / "fresh", plan, workers=1, progress=False)
    # a "killed" run: the plan file and episodes 0 and 2 only
    part = tmp_path / "part"
    (part / "meta" / "sa_moe").mkdir(parents=True)
    (part / "meta" / "sa_moe" / "plan.json").write_text(
        json.dumps(plan.to_json(), indent=1, sort_keys=True)
    )
    for i, name, seed in plan.assignments():
        if i in (0, 2):
            _generate_one(str(part), i, name, seed, plan.to_json())
    with pytest.raises(lerobot.IncompleteDatasetError, match="resume"):
        lerobot.LeRobotDataset(part)
    assert lerobot.written_episodes(part) == [0, 2]
    other = make_plan({"speech_manipulation": 1.0}, "test", 4, env="tabletop")
    with pytest.raises(GenerateError, match="other settings.*counts"):
        generate(part, other, workers=1, progress=False)
    generate(part, plan, workers=2, progress=False)  # resumes with 2 processes
    a, b = _episodes(fresh), _episodes(part)
    assert len(a) == len(b) == 4
    for x, y in zip(a, b):
        assert x.meta() == y.meta()
        np.testing.assert_array_equal(x.actions, y.actions)
        np.testing.assert_array_equal(x.audio, y.audio)
        for k in x.frames:
            np.testing.assert_array_equal(x.frames[k], y.frames[k])
    assert [e.task for e in a] == plan.order
    info = json.loads((fresh / "meta" / "info.json").read_text())
    assert info["sa_moe"]["manifest"]["plan"] == plan.to_json()
    assert info["sa_moe"]["manifest"]["seeds"] == {
        "speech_manipulation": [0, 1],
        "defective_instruction": [0, 1],
    }


def test_cli_generate_and_describe(tmp_path, capsys):
    out = tmp_path / "ds"
    rc = main(["data", "generate", "task=barge_in", "episodes=2", "split=validation",
               f"out={out}", "data.workers=1", "data.progress=false"])  # fmt: skip
    assert rc == 0
    capsys.readouterr()
    assert main(["data", "describe", str(out), "data.json=true"]) == 0
    text = capsys.readouterr().out
    summary = json.loads(text[text.index("{\n") :])
    assert summary["counts"] == {"barge_in/validation": 2}
    assert summary["per_task"]["barge_in"]["answers"] == 2
    assert "[100000, 200000)" in text  # the split table: validation's seed range
    # with an experiment: ids per block as its layout cuts them (64 px -> 8x8 VQ codes, 5 speech
    # embeddings per 1 s block), then its tokenized cache
    assert main(["data", "describe", str(out), "experiment=ellsa", "data.json=true"]) == 0
    text = capsys.readouterr().out
    tokens = json.loads(text[text.index("{\n") :])["tokens"]["barge_in"]
    assert tokens["image_front/block"] == 64 and tokens["speech_in/block"] == 5
    assert tokens["text_out/block"] > 0 and tokens["action_out/block"] > 0
    assert main(["data", "cache", str(out), "experiment=ellsa"]) == 0
    assert "2 episodes cached" in capsys.readouterr().out
    (root,) = (out / "cache").iterdir()
    assert (root / "manifest.json").is_file() and len(list((root / "episodes").glob("*.json"))) == 2
    # a trainer reading through the cache decodes no video and gets the same blocks
    from sa_moe.builders import experiment
    from sa_moe.data.cache import dataset_cache
    from sa_moe.data.timeline import episode_timeline

    system = experiment("ellsa", parts=("model", "tokenizers", "encoders", "modalities", "layout"))
    cache = dataset_cache(out, system, build=False)
    ds = lerobot.LeRobotDataset(out)
    bare = ds.episode(1, frame_keys=[])
    assert not bare.frames
    fast = episode_timeline(bare, system, cache=cache, key=1, encode_inputs=False)
    full = episode_timeline(ds.episode(1), system, encode_inputs=False)
    assert [b.content for b in fast.blocks] == [b.content for b in full.blocks]
    assert main(["data", "generate", "task=calvin_chain", "episodes=1", f"out={tmp_path}/c"]) == 1
    err = capsys.readouterr().err
    assert "runs on playtable, not env=tabletop" in err
    assert main(["data", "generate", "task=speech_manipulation", "env=libero", "episodes=1",
                 f"out={tmp_path}/l"]) == 1  # fmt: skip
    err = capsys.readouterr().err
    assert "env=libero (the real benchmark's adapter) has no scripted demonstrator" in err
    assert "sa-moe data import" in err and not (tmp_path / "l" / "plan.json").exists()
    assert main(["data", "frobnicate"]) == 2
