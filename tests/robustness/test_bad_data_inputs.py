"""Bad input to the data surface (``sa-moe data``, tasks, episodes, load-time cutting) gets one
clear error naming the thing, the value and the way out, before any episode is generated."""

from __future__ import annotations

import numpy as np
import pytest

from sa_moe.cli import main
from sa_moe.data.episode import Answer, EpisodeError, RecordedEpisode, Speech
from sa_moe.registry import reset_plugin_manager


@pytest.fixture(autouse=True)
def _builtins_only(monkeypatch):
    monkeypatch.setenv("SA_MOE_DISABLE_PLUGIN_AUTOLOAD", "1")
    reset_plugin_manager()
    yield
    reset_plugin_manager()


GEN = ["data", "generate", "episodes=2", "data.progress=false"]
CLI_CASES = [
    (GEN, "GenerateError", "no task given: pass task=<name>"),
    ([*GEN, "task=asr", "episodes=0"], "GenerateError", "data.episodes must be >= 1, got 0"),
    ([*GEN, "task=asrr"], "UnknownPluginError", "asr"),
    ([*GEN, "task=asr", "split=dev"], "SplitError", "unknown split 'dev'; choose one of"),
    (
        [*GEN, "task=asr", "data.seed_offset=-1"],
        "DataConfigError",
        "data.seed_offset=-1 must be >= 0",
    ),
    ([*GEN, "data.tasks={asr: 0}"], "GenerateError", "task 'asr' has mixture weight 0.0"),
    ([*GEN, "task=asr", "data.tasks={asr: 1}"], "DataConfigError", "both given; use one"),
    ([*GEN, "task=calvin_chain"], "GenerateError", "runs on playtable, not env=tabletop"),
    (
        [*GEN, "task=asr", "data.params={spoken_qa: {x: 1}}"],
        "GenerateError",
        "names task(s) ['spoken_qa'] that data.tasks lacks",
    ),
    (
        [*GEN, "task=asr", "data.params={asr: {x: 1}}"],
        "TaskError",
        "takes no parameters, got ['x']",
    ),
    (
        [*GEN, "task=barge_in", "data.params={barge_in: {suites: [kitchen]}}"],
        "TaskError",
        "unknown suite(s) ['kitchen']",
    ),
    (
        [*GEN, "task=asr", "data.workers=zero"],
        "DataConfigError",
        "data.workers='zero' is not an integer",
    ),
    ([*GEN, "task=asr", "data.workers=0"], "DataConfigError", "data.workers=0 must be >= 1"),
    ([*GEN, "task=asr", "data.image_size=4"], "DataConfigError", "data.image_size=4 must be >= 8"),
    (
        [*GEN, "task=asr", "split=test", "data.seed_offset=99999"],
        "SplitError",
        "into another split's",
    ),
    (["data", "describe", "/nonexistent/ds"], "DataConfigError", "/nonexistent/ds does not exist"),
    (["data", "import", "/nonexistent/ds"], "DataConfigError", "needs an existing dataset PATH"),
    (["data", "cache", "/nonexistent/ds"], "DataConfigError", "needs an existing dataset PATH"),
]


@pytest.mark.parametrize(
    ("argv", "cls", "words"), CLI_CASES, ids=[" ".join(c[0][2:]) for c in CLI_CASES]
)
def test_data_cli_bad_input_is_one_clear_line(argv, cls, words, capsys, tmp_path):
    out = tmp_path / "ds"
    rc = main([*argv, f"out={out}"] if argv[1] == "generate" else argv)
    err = capsys.readouterr().err
    assert rc == 1, err
    line = next(ln for ln in err.splitlines() if ln.startswith("sa-moe data:"))
    assert cls in line and words in line, line
    assert not (out / "meta" / "info.json").exists()  # nothing generated
    assert not out.exists() or not list(out.glob("data/**/*.parquet"))


def test_generate_without_out_names_the_key(capsys):
    assert main([*GEN, "task=asr"]) == 1
    assert "writes a dataset: pass out=DIR" in capsys.readouterr().err


def test_import_policy_and_not_a_dataset(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["data", "import", str(empty), f"out={tmp_path}/o", "data.out_of_range=clip"]) == 1
    assert "data.out_of_range='clip': choose refuse or report" in capsys.readouterr().err
    assert main(["data", "describe", str(empty)]) == 1
    err = capsys.readouterr().err
    assert "DatasetError" in err or "IncompleteDatasetError" in err
    assert str(empty) in err
    assert main(["data", "frobnicate"]) == 2
    assert "give a subcommand, one of generate, describe, import, cache" in capsys.readouterr().err
    assert main(["data", "describe", str(empty), str(tmp_path)]) == 2  # two PATHs
    assert "one PATH at most" in capsys.readouterr().err


def _episode(**kw):
    base = dict(
        task="asr",
        split="train",
        seed=1,
        duration=2.0,
        audio=np.zeros(32000, np.float32),
        speech=[Speech("hello", 0.2, 1.0, "utterance")],
        answers=[Answer("hello", 1.0, "transcript", 0)],
        mode="speech_only",
        prompt="asr",
    )
    base.update(kw)
    return RecordedEpisode(**base)


EPISODE_CASES = [
    ("stereo audio", dict(audio=np.zeros((32000, 2), np.float32)), "float32 [samples] (mono)"),
    ("int16 audio", dict(audio=np.zeros(32000, np.int16)), "float32 [samples] (mono)"),
    (
        "audio longer than the episode",
        dict(audio=np.zeros(48000, np.float32)),
        "exceed the duration",
    ),
    ("zero duration", dict(duration=0.0, audio=np.zeros(0, np.float32)), "duration must be > 0 s"),
    ("speech past the end", dict(speech=[Speech("hi", 1.5, 2.5)]), "outside 0..2.000 s"),
    ("unknown speech kind", dict(speech=[Speech("hi", 0.1, 0.5, "shout")]), "kind 'shout' not in"),
    ("answer to no speech", dict(answers=[Answer("x", 1.0, "answer", 3)]), "replies to speech 3"),
    ("empty answer", dict(answers=[Answer(" ", 1.0, "answer", 0)]), "answer 0 is empty"),
    ("unknown answer kind", dict(answers=[Answer("x", 1.0, "song", 0)]), "kind 'song' not in"),
    (
        "frames without fps",
        dict(
            actions=np.zeros((4, 7), np.float32), frames={"cam": np.zeros((4, 8, 8, 3), np.uint8)}
        ),
        "4 frames but fps=0.0",
    ),
    (
        "frames of another length",
        dict(
            fps=20.0,
            actions=np.zeros((4, 7), np.float32),
            frames={"cam": np.zeros((3, 8, 8, 3), np.uint8)},
        ),
        "'cam' has 3 steps, actions 4",
    ),
    (
        "float frames",
        dict(
            fps=20.0,
            actions=np.zeros((4, 7), np.float32),
            frames={"cam": np.zeros((4, 8, 8, 3), np.float32)},
        ),
        "must be uint8 [T, H, W, 3]",
    ),
    (
        "camera role naming no frames",
        dict(
            fps=20.0,
            actions=np.zeros((4, 7), np.float32),
            frames={"cam": np.zeros((4, 8, 8, 3), np.uint8)},
            cameras={"front": "agentview_image"},
        ),
        "camera 'front' names 'agentview_image'",
    ),
]


@pytest.mark.parametrize(("what", "kw", "words"), EPISODE_CASES, ids=[c[0] for c in EPISODE_CASES])
def test_an_inconsistent_episode_is_refused_by_name(what, kw, words):
    with pytest.raises(EpisodeError, match="episode asr/train/seed 1") as e:
        _episode(**kw).validate()
    assert words in str(e.value)


def test_tasks_refuse_what_they_cannot_do():
    from sa_moe.tasks import make_task
    from sa_moe.tasks.scenario import TaskError
    from sa_moe.tasks.splits import SplitError, episode_seed

    with pytest.raises(
        TaskError, match="does not run on env 'kitchen'; it runs on tabletop, playtable"
    ):
        make_task("barge_in", env="kitchen")
    with pytest.raises(TaskError, match="does not run on env 'tabletop'; it runs on no env"):
        make_task("asr", env="tabletop")
    with pytest.raises(TaskError, match="length must be 1..5, got 7"):
        make_task("calvin_chain", length=7)
    with pytest.raises(SplitError, match="must be >= 0"):
        episode_seed("train", -1)
    with pytest.raises(Exception, match="unknown split 'dev'"):
        make_task("asr").scenario(1, "dev")


def test_a_missing_stream_is_named_before_anything_is_encoded():
    from sa_moe.builders import experiment
    from sa_moe.data.timeline import TimelineError, episode_timeline

    system = experiment("ellsa", parts=("model", "tokenizers", "encoders", "modalities", "layout"))
    ep = _episode(
        task="speech_manipulation",
        mode="default",
        prompt="default",
        answers=[],
        fps=20.0,
        actions=np.zeros((40, 7), np.float32),
        acting=np.zeros(40, bool),
        frames={"agentview_image": np.zeros((40, 64, 64, 3), np.uint8)},
        cameras={"front": "agentview_image"},
    )
    with pytest.raises(TimelineError, match="image_wrist.*reads 'robot0_eye_in_hand_image'"):
        episode_timeline(ep, system)
    with pytest.raises(TimelineError, match="no system prompt 'chat'"):
        episode_timeline(_episode(prompt="chat"), system)
