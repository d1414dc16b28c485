"""Per task, on real generated episodes: the labels sit where the layout says, at 1 s and at
0.48 s blocks (silence while the user speaks, the answer from the block after its speech ends,
the dummy action while not acting, no action after a barge-in or for a rejection)."""

from __future__ import annotations

import functools
import math

import pytest
import torch

from sa_moe.data.timeline import episode_timeline
from sa_moe.sequence import tokens as tk

from .test_tasks import TASK_ENVS, episode, voice  # noqa: F401 (voice: the fixture)

EXPERIMENTS = {"ellsa": 1.0, "ellsa_block048": 0.48}


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@functools.cache
def system(name):
    from sa_moe.builders import experiment

    return experiment(name, parts=("model", "tokenizers", "encoders", "modalities", "layout"))


def blocks_overlapping(start, end, B):
    return set(range(math.floor(start / B), math.ceil(end / B)))


@pytest.mark.parametrize("experiment", list(EXPERIMENTS))
@pytest.mark.parametrize("name,env", TASK_ENVS, ids=[f"{n}-{e}" for n, e in TASK_ENVS])
def test_labels_sit_where_the_layout_says(voice, name, env, experiment):  # noqa: F811
    _, ep = episode(voice, name, env)
    sys_ = system(experiment)
    B = EXPERIMENTS[experiment]
    tl = episode_timeline(ep, sys_, encode_inputs=False)
    layout = sys_.layout_for(ep.mode)
    assert tl.num_blocks >= math.ceil(ep.duration / B - 1e-9)
    assert tuple(tl.prompt_ids) == tuple(sys_.prompt_ids[ep.prompt])
    if ep.mode == "speech_only":  # the released speech-only block: one empty image slot
        assert [s.name for s in layout.segments][:2] == ["speech_in", "image"]
    text = sys_.modality("text_out")
    budget = layout.segment("text_out").budget
    said: dict[int, tuple] = {}
    for ans in ep.answers:
        ids = [*text.text_ids(ans.text), tk.SILENCE]
        start = math.floor(ans.start / B) + 1
        chunks = [tuple(ids[i : i + budget]) for i in range(0, len(ids), budget)]
        for k, chunk in enumerate(chunks):
            said[start + k] = chunk
    speaking = set()
    for s in ep.speech:
        speaking |= blocks_overlapping(s.start, s.end, B)
    for b, block in enumerate(tl.blocks):
        got = tuple(block.content["text_out"])
        if b in said:
            assert got == said[b], f"block {b}"
        else:
            assert got == (tk.SILENCE,), f"block {b} should be silent"
    assert not speaking & set(said)  # nothing is said while the user speaks
    # actions: content exactly in the blocks that hold an acting step
    # block k starts at step floor(k * fps * B): the frame before its actions (the loader's rule)
    spb = ep.fps * B

    def block_of_step(t):
        k = math.floor(t / spb)
        return k + 1 if math.floor((k + 1) * spb + 1e-9) <= t else k

    acting_blocks = {block_of_step(t) for t in range(ep.num_frames) if ep.acting[t]}
    has_action = {b for b, blk in enumerate(tl.blocks) if "action_out" in blk.content}
    if ep.mode == "speech_only" or name == "defective_instruction":
        assert not has_action
    else:
        assert has_action == acting_blocks and has_action
    if name == "barge_in":
        cmd = ep.speech[1]
        stop_block = math.floor(cmd.end / B)
        assert max(has_action) <= stop_block  # the motion ends in the block the command ends
        assert min(said) == stop_block + 1
        assert text.decode(layout.segment("text_out"), list(said[min(said)])).words.startswith(
            "Action"
        )
    if name == "speech_manipulation":  # from the block holding the first step after the speech
        first_step = math.ceil(ep.speech[0].end * ep.fps - 1e-9)
        assert min(has_action) == block_of_step(first_step)
