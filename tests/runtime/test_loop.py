import json

import numpy as np
import pytest

from sa_moe.plugins.envs.tabletop import TabletopEnv
from sa_moe.plugins.speech.tts import EspeakSynthesizer
from sa_moe.runtime import DuplexSession
from sa_moe.runtime.loop import Utterance, place_speech, run_episode, write_outputs

from .conftest import make_system
from .test_session import _always_cancel


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    tts = EspeakSynthesizer(cache_dir=tmp_path_factory.mktemp("tts"))
    return lambda text, seed: tts.synthesize(text, seed=seed)


def test_place_speech_puts_utterances_at_their_times(synth):
    script = [
        Utterance(0.5, "pick up the bowl", "instruction"),
        Utterance(3.0, "pause here", "interrupt"),
    ]
    audio, spans = place_speech(script, synth, 5.0)
    assert audio.shape == (80000,)
    assert np.abs(audio[:8000]).max() == 0  # silent before 0.5 s
    assert np.abs(audio[8000:16000]).max() > 0.05
    assert [round(s, 2) for s, _, _ in spans] == [0.5, 3.0]
    assert np.abs(audio[48000:52000]).max() > 0.05


def test_env_loop_runs_and_writes_record_timeline_and_video(fast_tok, synth, tmp_path):
    session = DuplexSession(make_system(fast_tok), max_action_tokens=10)
    env = TabletopEnv("spatial", 0, image_size=64)
    try:
        rec, frames = run_episode(
            session,
            env,
            [Utterance(0.2, env.instruction, "instruction")],
            synthesize=synth,
            seconds=4,
            steps_per_action=2,
            progress=False,
        )
    finally:
        env.close()
    assert len(rec.blocks) == 4 and rec.ended_by == "end_of_script"
    assert rec.blocks[0].heard == [env.instruction]
    assert sum(b.env_steps for b in rec.blocks) == rec.env_steps == 4 * 10 * 2
    assert len(frames) == 4 and frames[0].shape == (64, 64, 3)
    assert rec.latency["realtime_factor_p90"] > 0
    paths = write_outputs(rec, frames, tmp_path / "run")
    data = json.loads(paths["record"].read_text())
    assert data["instruction"] == env.instruction and len(data["blocks"]) == 4
    assert paths["timeline"].stat().st_size > 1000
    import imageio.v3 as iio

    gif = iio.imread(paths["video"], index=None)  # GIF writers merge identical frames
    distinct = {f.tobytes() for f in frames}
    assert 1 <= gif.shape[0] <= 4 and gif.shape[0] == len(distinct)


def test_action_cancelled_holds_the_arm_in_the_simulator(fast_tok, synth):
    system = make_system(fast_tok)
    system.tokenizers["text"] = system.modalities["text"].tokenizer
    _always_cancel(system)
    session = DuplexSession(system, max_action_tokens=10)
    env = TabletopEnv("spatial", 0, image_size=64)
    positions = []
    try:
        rec, _ = run_episode(
            session,
            env,
            [Utterance(0.1, "hold it right there", "interrupt")],
            synthesize=synth,
            seconds=3,
            steps_per_action=2,
            progress=False,
            on_block=lambda k, out, obs: positions.append(obs["robot0_eef_pos"].copy()),
        )
    finally:
        env.close()
    assert all(b.cancelled and not b.acting for b in rec.blocks)
    start = positions[0]
    for p in positions[1:]:
        np.testing.assert_allclose(p, start, atol=2e-3)  # the arm did not move


def test_a_simulator_fault_mid_episode_ends_it_cleanly_keeping_the_record(fast_tok, synth):
    class Faulty(TabletopEnv):
        def step(self, action):
            if self.steps == 25:
                raise RuntimeError("physics diverged")
            return super().step(action)

    session = DuplexSession(make_system(fast_tok), max_action_tokens=10)
    env = Faulty("spatial", 0, image_size=64)
    try:
        rec, frames = run_episode(
            session, env, [Utterance(0.2, env.instruction, "instruction")], synthesize=synth,
            seconds=5, steps_per_action=2, progress=False,
        )  # fmt: skip
    finally:
        env.close()
    assert rec.ended_by == "env_error" and len(rec.blocks) == 2  # block 1 hit step 25
    assert rec.blocks[-1].problems[-1] == "env error at step 25: RuntimeError: physics diverged"
    assert rec.env_steps == 25 and rec.latency["realtime_factor_p90"] > 0
