import json

from sa_moe.commands.run import run_command
from sa_moe.conf import compose


def test_sa_moe_run_on_the_embedded_default(tmp_path):
    """The README's main job: tiny ELLSA from its config, the shipped tokenizers, espeak speech,
    the tabletop simulator; writes the record, the timeline and the video."""
    cfg = compose(
        [
            "experiment=ellsa",
            "env=tabletop",
            "run.seconds=3",
            "run.progress=false",
            f"run.out_dir={tmp_path}",
            "run.events=[{at: 1.5, text: 'What are you holding?', kind: query}]",
        ]
    )
    out = run_command(cfg)
    rec = out["record"]
    assert len(rec.blocks) == 3
    assert rec.script[1].text == "What are you holding?" and rec.blocks[1].heard
    data = json.loads((tmp_path / "episode.json").read_text())
    assert data["latency"]["realtime_factor_p90"] > 0
    assert data["format"] == "sa-moe.run-episode/1" and data["experiment"] == "ellsa"
    assert (data["suite"], data["seed"]) == ("spatial", 0)
    assert "ellsa-tiny" in data["checkpoint"]  # checkpoint=auto: the shipped trained default
    assert (tmp_path / "timeline.png").stat().st_size > 1000
    assert (tmp_path / "front.gif").exists()
    # one MP4 to watch and hear: a frame per block held for the block, the user's speech as sound
    import av
    import numpy as np

    with av.open(str(tmp_path / "episode.mp4")) as c:
        video, audio = c.streams.video[0], c.streams.audio[0]
        assert float(video.duration * video.time_base) == 3.0 and audio.rate == 16000
        sound = np.concatenate([f.to_ndarray() for f in c.decode(audio=0)], axis=1)
    user = rec.audio["user"]
    n = min(sound.shape[1], len(user))
    assert np.corrcoef(sound[0, :n], user[:n])[0, 1] > 0.99  # left: the user, AAC round trip
    assert np.abs(sound[1]).max() < 1e-3  # right: the model, which has no voice here
    assert rec.env_steps == sum(b.env_steps for b in rec.blocks) > 0


def test_a_bad_context_cap_is_refused_before_the_build(tmp_path):
    import pytest

    from sa_moe.commands.run import RunConfigError

    for bad in ("abc", 0, 2.5):
        cfg = compose(
            [
                "experiment=ellsa",
                "env=tabletop",
                f"run.context_blocks={bad}",
                f"run.out_dir={tmp_path / 'x'}",
            ]
        )
        with pytest.raises(RunConfigError, match=r"run.context_blocks=.*whole number of blocks"):
            run_command(cfg)
    assert not (tmp_path / "x").exists()
