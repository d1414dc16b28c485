"""Bad input gets a clear error (class + the thing, the value, the way out) before expensive work.

Each case is one bad input as a user would type or pass it; the assertion is the error's class and
the key words of its message. (The reliability issue grows this suite to the whole surface.)
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from sa_moe.cli import main
from sa_moe.registry import reset_plugin_manager


@pytest.fixture(autouse=True)
def _builtins_only(monkeypatch):
    monkeypatch.setenv("SA_MOE_DISABLE_PLUGIN_AUTOLOAD", "1")
    reset_plugin_manager()
    yield
    reset_plugin_manager()


CLI_CASES = [
    (
        ["run", "experiment=ellsa", "run.seconds=abc"],
        "RunConfigError",
        "run.seconds='abc' is not a float",
    ),
    (["run", "experiment=ellsa", "run.seconds=0"], "RunConfigError", "run.seconds=0 must be > 0"),
    (
        ["run", "experiment=ellsa", "run.actions_per_second=0"],
        "RunConfigError",
        "run.actions_per_second=0 must be > 0",
    ),
    (
        ["run", "experiment=ellsa", "run.max_action_tokens=0"],
        "RunConfigError",
        "run.max_action_tokens=0 must be > 0",
    ),
    (
        ["run", "experiment=ellsa", "run.backend=fast"],
        "RunConfigError",
        "choose run.backend=incremental or run.backend=reprefill",
    ),
    (
        ["run", "experiment=ellsa", "run.threads=zero"],
        "ThreadsError",
        "threads='zero': give 'auto' or a positive number",
    ),
    (
        ["run", "experiment=ellsa", "run.seconds=3", "run.instruction_at=5"],
        "RunConfigError",
        "run.instruction_at=5 is outside the 3 s script",
    ),
    (
        ["run", "experiment=ellsa", "run.seconds=3", "run.events=[{at: 4, text: hi}]"],
        "RunConfigError",
        "run.events[0] at 4 s is outside the 3 s script",
    ),
    (
        ["run", "experiment=ellsa", "run.events=[{text: hi}]"],
        "RunConfigError",
        "needs 'at' (seconds) and 'text'",
    ),
    (
        ["run", "experiment=ellsa", "run.events=[{at: soon, text: hi}]"],
        "RunConfigError",
        "run.events[0].at='soon' is not a number",
    ),
    (["run", "experiment=ellsa", "env=libero"], "EnvError", "the real LIBERO is not installed"),
    (["run", "experiment=ellsa", "env=calvin"], "EnvError", "the real CALVIN is not installed"),
    (["run", "experiment=ellsa", "env.suite=kitchen"], "EnvError", "unknown suite 'kitchen'"),
    (
        ["describe", "experiment=ellsa", "size=paper"],
        "BuildError",
        "paths.speech_llm, paths.univla_libero",
    ),
    (
        ["describe", "experiment=dense", "size=paper", "paths.speech_llm=/nonexistent/llama"],
        "BuildError",
        "paths.speech_llm='/nonexistent/llama' does not exist",
    ),
    (
        ["describe", "experiment=ellsa", "size.vocab.image_offset=3500"],
        "BuildError",
        "FAST (action) ids [3071, 4094] overlap image (image) ids [3500, 3755]",
    ),
    (
        ["describe", "experiment=ellsa", "size.vocab.image_offset=5000"],
        "BuildError",
        "fall outside its vocabulary",
    ),
    (
        ["describe", "experiment=ellsa", "modalities.text._plugin_=txt"],
        "UnknownPluginError",
        "did you mean 'text'",
    ),
    (
        [
            "describe",
            "experiment=ellsa",
            "+modalities.text2={_plugin_: text, _refs_: {tokenizer: tokenizers.text}}",
        ],
        "BuildError",
        "modalities.text and modalities.text2 both build modality 'text'",
    ),
    (
        ["describe", "experiment=ellsa", '+layout.segments.0.end_token="<|speech_stop|>"'],
        "LayoutError",
        "disagrees with modality 'speech'",
    ),
    (
        ["describe", "experiment=ellsa", "layout.segments.0.modality=sound"],
        "UnknownPluginError",
        "unknown modality 'sound'",
    ),
    (
        ["describe", "experiment=ellsa", "~modalities.image.cameras.image_wrist"],
        "ModalityError",
        "image segment 'image_wrist' names no camera",
    ),
]


@pytest.mark.parametrize(
    ("argv", "cls", "words"), CLI_CASES, ids=[" ".join(c[0][1:]) for c in CLI_CASES]
)
def test_cli_bad_input_is_one_clear_line(argv, cls, words, capsys, tmp_path):
    argv = [*argv, f"out={tmp_path / 'run'}"] if argv[0] == "run" else argv
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "(the traceback: add --debug)", err
    assert err[-2].startswith(f"sa-moe {argv[0]}: {cls}: "), err
    assert words in err[-2], err[-2]
    assert not list(tmp_path.glob("run/*")), "nothing is written when the input is bad"


def test_out_that_is_a_file_is_refused_before_the_episode(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("keep me")
    assert main(["run", "experiment=ellsa", f"out={f}/x"]) == 1
    assert "is a file, not a directory; choose another out=" in capsys.readouterr().err
    assert f.read_text() == "keep me"


@pytest.fixture(scope="module")
def session():
    from sa_moe.builders import ellsa
    from sa_moe.runtime import DuplexSession

    return DuplexSession(ellsa(), max_action_tokens=4)


def _obs(rng, size=64):
    return {k: rng.integers(0, 255, (size, size, 3), dtype=np.uint8)
            for k in ("agentview_image", "robot0_eye_in_hand_image")}  # fmt: skip


SESSION_CASES = [
    (
        "stereo [S, 2] audio",
        lambda r: (np.zeros((16000, 2), np.float32), _obs(r)),
        "audio has shape (16000, 2)",
    ),
    (
        "two streams [2, S] on a B=1 stream",
        lambda r: (np.zeros((2, 16000), np.float32), _obs(r)),
        "audio has shape (2, 16000)",
    ),
    (
        "half a block of audio",
        lambda r: (np.zeros(8000, np.float32), _obs(r)),
        "a speech block must be [16000]",
    ),
    ("NaN audio", lambda r: (np.full(16000, np.nan, np.float32), _obs(r)), "non-finite samples"),
    (
        "no frames at all",
        lambda r: (np.zeros(16000, np.float32), {}),
        "reads observation 'agentview_image'",
    ),
    (
        "a misspelt camera key",
        lambda r: (
            np.zeros(16000, np.float32),
            {"agentview_img": 0, **{k: v for k, v in _obs(r).items() if k != "agentview_image"}},
        ),
        "it has ['agentview_img', 'robot0_eye_in_hand_image']",
    ),
    (
        "a grey frame [H, W]",
        lambda r: (np.zeros(16000, np.float32), {k: v[..., 0] for k, v in _obs(r).items()}),
        "frames must be uint8 [B, H, W, 3]",
    ),
]


@pytest.mark.parametrize(
    ("what", "make", "words"), SESSION_CASES, ids=[c[0] for c in SESSION_CASES]
)
def test_session_bad_block_is_refused_by_name(session, what, make, words):
    from sa_moe.errors import SaMoeError
    from sa_moe.runtime import BlockInput

    audio, obs = make(np.random.default_rng(0))
    session.reset(1)
    with pytest.raises(SaMoeError) as info:
        session.step(BlockInput(audio, obs))
    assert words in str(info.value)
    assert session.block == 0  # nothing was consumed


def _model_cases():
    import torch

    ids = torch.zeros(1, 4, dtype=torch.long)
    route = torch.zeros(1, 4, dtype=torch.long)
    return [
        (
            "an empty sequence",
            dict(input_ids=ids[:, :0], expert_ids=route[:, :0]),
            "an empty sequence (T = 0)",
        ),
        (
            "position_ids of the wrong length",
            dict(input_ids=ids, expert_ids=route, position_ids=torch.arange(3)[None]),
            "position_ids has shape (1, 3), input_ids (1, 4)",
        ),
        (
            "labels on padding",
            dict(
                input_ids=ids,
                expert_ids=route,
                attention_mask=torch.tensor([[1, 1, 0, 0]]),
                labels=torch.ones(1, 4, dtype=torch.long),
            ),
            "labels on padding positions",
        ),
        (
            "a cache of another batch size",
            dict(input_ids=ids, expert_ids=route, cache="B2"),
            "the cache holds 2 item(s), the inputs 1",
        ),
        (
            "positions fed backwards into a cache",
            dict(input_ids=ids, expert_ids=route, position_ids=torch.arange(4)[None], cache="used"),
            "positions only grow",
        ),
    ]


@pytest.mark.parametrize(
    ("what", "kwargs", "words"), _model_cases(), ids=[c[0] for c in _model_cases()]
)
def test_model_inputs_that_would_be_wrong_are_refused(session, what, kwargs, words):
    import torch

    from sa_moe.model.model import ModelInputError

    model = session.system.model
    kwargs = dict(kwargs)
    if kwargs.get("cache") == "B2":
        kwargs["cache"] = model.new_cache(2)
    elif kwargs.get("cache") == "used":
        cache = model.new_cache(1)
        model(
            input_ids=torch.zeros(1, 6, dtype=torch.long),
            expert_ids=torch.zeros(1, 6, dtype=torch.long),
            cache=cache,
        )
        kwargs["cache"] = cache
    with pytest.raises(ModelInputError, match=re.escape(words)):
        model(**kwargs)


def test_stereo_audio_to_the_speech_front_end_is_named_not_read_as_16000_utterances(session):
    from sa_moe.plugins.speech.audio import AudioError

    frontend = session.system.encoders["speech_frontend"]
    with pytest.raises(
        AudioError, match=r"reads as 16000 utterances of 2 samples; a \[samples, channels\]"
    ):
        frontend.utterance_embeddings(np.zeros((16000, 2), np.float32))
