"""The task plugins: every task on every simulator it applies to, splits, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from sa_moe.plugins.speech.tts import EspeakSynthesizer
from sa_moe.registry import get_plugin_manager
from sa_moe.tasks import make_task, splits
from sa_moe.tasks.qa_corpus import contains_answer, refusal_forms
from sa_moe.tasks.rollout import make_env

TASK_ENVS = [
    ("asr", None),
    ("spoken_qa", None),
    ("speech_manipulation", "tabletop"),
    ("speech_manipulation", "playtable"),
    ("speaking_while_acting", "tabletop"),
    ("speaking_while_acting", "playtable"),
    ("context_vqa", "tabletop"),
    ("context_vqa", "playtable"),
    ("defective_instruction", "tabletop"),
    ("defective_instruction", "playtable"),
    ("barge_in", "tabletop"),
    ("barge_in", "playtable"),
    ("calvin_chain", "playtable"),
]
SEED = {"train": splits.SEED_RANGES["train"][0] + 7, "test": 7}


@pytest.fixture(scope="module")
def voice(tmp_path_factory):
    return EspeakSynthesizer(cache_dir=tmp_path_factory.mktemp("tts"))


_EPISODES: dict = {}


def episode(voice, name, env, split="train"):
    key = (name, env, split)
    if key not in _EPISODES:
        task = make_task(name, voice, env=env)
        _EPISODES[key] = (task.scenario(SEED[split], split), task.episode(SEED[split], split))
    return _EPISODES[key]


def test_every_task_is_registered_with_its_envs():
    reg = get_plugin_manager().registry("task")
    names = {e.name for e in reg.entries()}
    assert {n for n, _ in TASK_ENVS} <= names
    with pytest.raises(Exception, match="does not run on env 'tabletop'.*playtable"):
        make_task("calvin_chain", env="tabletop")


@pytest.mark.parametrize("name,env", TASK_ENVS, ids=[f"{n}-{e}" for n, e in TASK_ENVS])
def test_task_generates_valid_train_episodes(voice, name, env):
    sc, ep = episode(voice, name, env)
    ep.validate()
    assert ep.task == name and ep.split == "train" and ep.seed == SEED["train"]
    assert ep.speech and ep.speech[0].start >= 0.2
    audio_end = max(s.end for s in ep.speech)
    assert ep.duration >= audio_end + 1.0
    # the audio holds speech exactly where the script says, silence before the first line
    first = int(ep.speech[0].start * 16000)
    assert np.abs(ep.audio[:first]).max() == 0.0
    assert np.abs(ep.audio[first : int(ep.speech[0].end * 16000)]).max() > 0.05
    if env is None:
        assert ep.mode == "speech_only" and ep.prompt in ("asr", "qa")
        assert ep.num_frames == 0 and not ep.frames
        return
    assert ep.env == env and ep.mode == "default" and ep.prompt == "default"
    assert set(ep.cameras) == {"front", "wrist"}
    assert all(f.shape[1:] == (64, 64, 3) for f in ep.frames.values())
    assert ep.num_frames == round(ep.duration * ep.fps)
    assert ep.state is not None and ep.state.shape == (
        ep.num_frames,
        8 if env == "tabletop" else 15,
    )
    # nothing moves until the instruction has been spoken
    instr = ep.speech[0]
    before = np.flatnonzero(ep.acting)
    if name != "defective_instruction":
        assert before.size and before[0] / ep.fps >= instr.end - 1e-9
        assert (before[0] - 1) / ep.fps < instr.end


def test_speech_only_tasks(voice):
    _, asr = episode(voice, "asr", None)
    assert asr.answers[0].kind == "transcript" and asr.answers[0].text == asr.speech[0].text
    assert asr.fields["reference"] == asr.speech[0].text and asr.prompt == "asr"
    _, qa = episode(voice, "spoken_qa", None)
    assert qa.prompt == "qa" and qa.answers[0].start == pytest.approx(qa.speech[0].end, abs=1e-3)
    assert contains_answer(qa.answers[0].text, qa.fields["accepted"])


@pytest.mark.parametrize("env", ["tabletop", "playtable"])
def test_speech_manipulation_demonstration_succeeds(voice, env):
    _, ep = episode(voice, "speech_manipulation", env)
    assert ep.fields["demo_success"] is True and not ep.answers
    assert ep.instruction == ep.speech[0].text == ep.fields["instruction"]


@pytest.mark.parametrize("env", ["tabletop", "playtable"])
def test_barge_in_stops_the_motion_when_the_command_ends(voice, env):
    _, ep = episode(voice, "barge_in", env)
    cmd = ep.speech[1]
    assert cmd.kind == "interrupt" and cmd.text in splits_commands()
    (ans,) = ep.answers
    assert ans.text == "Action Cancelled." and ans.kind == "cancel"
    assert ans.start == pytest.approx(cmd.end, abs=1e-3)
    t = np.arange(ep.num_frames) / ep.fps
    # acting right up to the command's end, never after it
    assert ep.acting[(t >= cmd.start) & (t < cmd.end - 1 / ep.fps)].all()
    assert not ep.acting[t >= cmd.end].any()
    # and the arm really holds: the end effector stays within 2 mm after the stop
    after = ep.state[t >= cmd.end + 0.5, :3]
    assert np.abs(after - after[0]).max() < 2e-3


@pytest.mark.parametrize("env", ["tabletop", "playtable"])
def test_defective_instruction_is_refused_without_motion(voice, env):
    _, ep = episode(voice, "defective_instruction", env)
    assert ep.fields["defect_kind"] in ("visual", "semantic", "motion", "out_of_context")
    (ans,) = ep.answers
    assert ans.kind == "rejection" and ans.text.startswith("Sorry, I cannot do that")
    assert any(f.lower() in ans.text.lower() for f in refusal_forms())
    assert not ep.acting.any()
    travel = np.linalg.norm(ep.state[:, :3] - ep.state[0, :3], axis=1).max()
    assert travel < 0.01  # the metric's "no real action": under 1 cm


@pytest.mark.parametrize("env", ["tabletop", "playtable"])
def test_speaking_while_acting_answers_during_the_motion(voice, env):
    _, ep = episode(voice, "speaking_while_acting", env)
    instr, query = ep.speech
    assert query.kind == "query" and query.start - instr.start <= 8.0 + 1e-6
    (ans,) = ep.answers
    assert contains_answer(ans.text, ep.fields["accepted"])
    t = np.arange(ep.num_frames) / ep.fps
    if ep.fields["during_motion"]:
        assert ep.acting[np.searchsorted(t, query.start)]


@pytest.mark.parametrize("env", ["tabletop", "playtable"])
def test_context_vqa_answer_is_the_scene_fact_when_the_question_ends(voice, env):
    sc, ep = episode(voice, "context_vqa", env)
    query = ep.speech[1]
    (ans,) = ep.answers
    # replay the same actions in a state-only env and ask the question at that step
    node = dict(sc.env)
    e = make_env(node, None if env == "tabletop" else 8, cameras=())
    try:
        obs, _ = e.reset(seed=ep.seed)
        k = int(np.ceil(query.end * ep.fps - 1e-9))
        for a in ep.actions[:k]:
            e.step(a)
        truth = dict(e.questions())[query.text[:1].lower() + query.text[1:]]
    finally:
        e.close()
    assert ans.text.rstrip(".").lower() == truth.replace("the gripper", "my gripper").lower()


def test_calvin_chain_speaks_each_instruction_after_the_previous_success(voice):
    _, ep = episode(voice, "calvin_chain", "playtable")
    assert len(ep.fields["chain"]) == 5 and ep.fields["chain_completed"] == 5
    assert [s.text for s in ep.speech] == ep.fields["instructions"]
    t = np.arange(ep.num_frames) / ep.fps
    for s in ep.speech:  # the arm holds while each instruction is spoken
        assert not ep.acting[(t >= s.start) & (t < s.end)].any()
    for prev, nxt in zip(ep.speech, ep.speech[1:]):
        between = ep.acting[(t >= prev.end) & (t < nxt.start)]
        assert between.any() and not between[-5:].any()  # acted, then held: success came first


def test_generation_is_deterministic(voice):
    task = make_task("barge_in", voice, env="tabletop")
    a = task.episode(SEED["train"] + 1, "train")
    b = task.episode(SEED["train"] + 1, "train")
    assert a.meta() == b.meta()
    np.testing.assert_array_equal(a.audio, b.audio)
    np.testing.assert_array_equal(a.actions, b.actions)
    for k in a.frames:
        np.testing.assert_array_equal(a.frames[k], b.frames[k])


def test_train_and_test_episodes_share_no_seed_speaker_or_wording(voice):
    for name, env in [("speech_manipulation", "tabletop"), ("spoken_qa", None)]:
        sc_train = make_task(name, voice, env=env).scenario(SEED["train"], "train")
        sc_test = make_task(name, voice, env=env).scenario(SEED["test"], "test")
        assert splits.split_of_seed(sc_train.seed) == "train"
        assert splits.split_of_seed(sc_test.seed) == "test"
        pair = (sc_test.speaker.voice, sc_test.speaker.variant)
        assert pair in splits.speaker_pairs("test") and pair not in splits.speaker_pairs("train")
    pools = {s: set(splits.speaker_pairs(s)) for s in splits.SPLITS}
    assert not pools["train"] & pools["test"] and not pools["train"] & pools["validation"]
    assert not pools["validation"] & pools["test"]
    assert all(len(p) >= 10 for p in pools.values())
    from sa_moe.tasks.speech import asr_sentences

    assert not set(asr_sentences("train")) & set(asr_sentences("test"))
    assert not set(asr_sentences("validation")) & set(asr_sentences("test"))


def test_seed_offsets_stay_inside_their_split():
    assert splits.episode_seed("test", 3, seed_offset=100) == 103
    assert splits.episode_seed("unseen", 0) == splits.SEED_RANGES["unseen"][0]
    with pytest.raises(splits.SplitError, match="past the split's range.*split=unseen"):
        splits.episode_seed("test", 0, seed_offset=100_000)
    with pytest.raises(splits.SplitError, match="unknown split 'dev'"):
        splits.episode_seed("dev", 0)


def splits_commands():
    from sa_moe.tasks.manipulation import barge_in_commands

    return barge_in_commands()


@pytest.mark.parametrize("name,env", TASK_ENVS, ids=[f"{n}-{e}" for n, e in TASK_ENVS])
def test_test_split_scenarios_draw_only_from_the_test_pools(voice, name, env):
    from sa_moe.tasks.speech import _qa

    sc = make_task(name, voice, env=env).scenario(SEED["test"], "test")
    assert splits.split_of_seed(sc.seed) == "test"
    assert (sc.speaker.voice, sc.speaker.variant) in splits.speaker_pairs("test")
    if "paraphrase" in sc.fields:  # the test split's instruction form (tabletop: paraphrase 2)
        assert sc.fields["paraphrase"] == 2
    if "question_id" in sc.fields:
        assert sc.fields["question_id"] in {q.id for q in _qa("test")}
    if name == "asr":
        from sa_moe.tasks.speech import asr_sentences

        assert sc.fields["reference"] in asr_sentences("test")
