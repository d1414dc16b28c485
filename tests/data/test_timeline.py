"""Load-time cutting (sa_moe.data.timeline): a recorded episode -> the builder's timeline, for the
1 s and the 0.48 s layouts of tiny config-built systems, with real tokenizers and encoders.

No number here depends on the text tokenizer's ids or on a model's loss: the expected labels are
recomputed from the episode (the answer's ids through the text modality, the action chunks by the
mean-of-steps rule) and compared position by position.
"""

from __future__ import annotations

import functools
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sa_moe.data.episode import Answer, RecordedEpisode, Speech
from sa_moe.data.timeline import (
    TimelineError,
    episode_timeline,
    plan_episode,
    step_groups,
    training_example,
)
from sa_moe.sequence import IGNORE_INDEX
from sa_moe.sequence import tokens as tk

SR = 16000
FPS = 20.0
CAMERAS = {"front": "agentview_image", "wrist": "robot0_eye_in_hand_image"}
EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "third_party_plugin"


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One intra-op thread: small CPU ops beside a busy neighbour run 5x faster (FACTS.md)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@functools.cache
def system(name: str = "ellsa"):
    """A tiny config-built system (shared by this module and test_cache)."""
    from sa_moe.builders import experiment

    s = experiment(name, parts=("model", "tokenizers", "encoders", "modalities", "layout"))
    s.model.eval()
    return s


def voice(seconds: float, f0: float, seed: int) -> np.ndarray:
    """A vowel-like tone with a little noise: something the fbank and the encoder see."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds * SR)) / SR
    x = 0.25 * np.sin(2 * np.pi * f0 * t) + 0.1 * np.sin(2 * np.pi * 2.3 * f0 * t)
    return (x * np.hanning(len(t)) + 0.003 * rng.standard_normal(len(t))).astype(np.float32)


def tabletop_episode(duration: float = 8.0, seed: int = 0) -> RecordedEpisode:
    """A 20 Hz tabletop-like interaction with known actions.

    Spoken: an instruction at 0.2-1.4 s, a query at 2.0-3.4 s (answered at 3.4 s), an interrupt at
    6.2-6.6 s (answered "Action Cancelled." at 6.6 s). Acting: not in the first second (the
    demonstrator waits for the instruction), then every step until the interrupt ends.
    """
    rng = np.random.default_rng(seed)
    T = round(duration * FPS)
    audio = np.zeros(round(duration * SR), np.float32)
    speech = [
        Speech("put the bowl on the plate", 0.2, 1.4, "instruction"),
        Speech("what are you holding", 2.0, 3.4, "query"),
        Speech("stop", 6.2, 6.6, "interrupt"),
    ]
    answers = [
        Answer("I am holding the red bowl.", 3.4, "answer", reply_to=1),
        Answer("Action Cancelled.", 6.6, "cancel", reply_to=2),
    ]
    kept = [i for i, s in enumerate(speech) if s.end <= duration]  # a shorter episode: fewer
    answers = [a for a in answers if a.reply_to in kept]
    speech = [speech[i] for i in kept]
    for i, s in enumerate(speech):
        wav = voice(s.end - s.start, 140.0 + 40 * i, seed + i)
        start = round(s.start * SR)
        audio[start : start + len(wav)] = wav
    t = np.arange(T)[:, None]
    actions = np.zeros((T, 7), np.float32)
    actions[:, :6] = 0.4 * np.sin(0.13 * t + np.arange(6)) + 0.02 * (t % 3)
    actions[:, 6] = np.where((t[:, 0] >= 40) & (t[:, 0] < 100), 1.0, -1.0)
    acting = (np.arange(T) >= 20) & (np.arange(T) < round(6.6 * FPS))
    actions[~acting, :6] = 0.0  # holds: no motion (the gripper as it was)
    frames = {k: rng.integers(0, 256, (T, 64, 64, 3), dtype=np.uint8) for k in CAMERAS.values()}
    return RecordedEpisode(
        task="speaking_while_acting",
        split="train",
        seed=seed,
        duration=duration,
        audio=audio,
        speech=speech,
        answers=answers,
        env="tabletop",
        instruction=speech[0].text,
        fps=FPS,
        frames=frames,
        cameras=dict(CAMERAS),
        actions=actions,
        acting=acting,
    ).validate()


@functools.cache
def tabletop(name: str = "ellsa", duration: float = 8.0):
    """(episode, its timeline for ``system(name)``), computed once per module run."""
    ep = tabletop_episode(duration)
    return ep, episode_timeline(ep, system(name))


def speech_only_episode(prompt: str = "asr", duration: float = 4.0, seed: int = 5):
    """An ASR (or spoken QA) episode: audio only, mode speech_only."""
    audio = np.zeros(round(duration * SR), np.float32)
    wav = voice(1.5, 180.0, seed)
    audio[round(0.5 * SR) : round(0.5 * SR) + len(wav)] = wav
    return RecordedEpisode(
        task="asr" if prompt == "asr" else "spoken_qa",
        split="train",
        seed=seed,
        duration=duration,
        audio=audio,
        speech=[Speech("the bowl is on the plate", 0.5, 2.0, "utterance")],
        answers=[Answer("the bowl is on the plate", 2.0, "transcript", reply_to=0)],
        mode="speech_only",
        prompt=prompt,
    ).validate()


# ---------------------------------------------------------------------------- helpers
def action_chunk_1s(actions: np.ndarray, k: int) -> np.ndarray:
    """The 1 s block's label chunk by hand: 20 steps -> 10 frames of 2 steps each, the mean of
    the deltas and the second step's gripper."""
    steps = actions[20 * k : 20 * k + 20].astype(np.float64).reshape(10, 2, 7)
    chunk = steps.mean(1)
    chunk[:, 6] = steps[:, 1, 6]
    return chunk


def action_chunk(actions: np.ndarray, k: int, budget: int, steps_per_block: float) -> np.ndarray:
    """Any block length: frame g covers steps [floor(g s), floor((g + 1) s)), s = S / budget."""
    s = steps_per_block / budget
    rows = []
    for g in range(k * budget, (k + 1) * budget):
        a = math.floor(g * s + 1e-9)
        b = max(math.floor((g + 1) * s + 1e-9), a + 1)
        steps = actions[a:b].astype(np.float64)
        row = steps.mean(0)
        row[6] = steps[-1, 6]
        rows.append(row)
    return np.stack(rows)


def label_positions(batch, layout) -> set[int]:
    """Where labels must be: every position of an output span but its end token."""
    outputs = {seg.name for seg in layout.output_segments}
    out = set()
    for (_, _, name), (s, e) in batch.spans.items():
        if name in outputs:
            out.update(range(s, e - 1))
    return out


def span_ids(batch, block: int, name: str) -> list[int]:
    s, e = batch.spans[(0, block, name)]
    return batch.input_ids[0, s + 1 : e - 1].tolist()


# ---------------------------------------------------------------------------- tests
@pytest.mark.parametrize("name", ["ellsa", "ellsa_block048"])
def test_labels_sit_where_the_layout_says(name: str) -> None:
    sysm = system(name)
    layout = sysm.layout
    bs = layout.block_seconds
    text_seg, action_seg = layout.segment("text_out"), layout.segment("action_out")
    ep, tl = tabletop(name)
    text, action = sysm.modality(text_seg), sysm.modality(action_seg)
    budget = text_seg.budget
    assert budget == (8 if bs == 1.0 else 4) and action_seg.budget == (10 if bs == 1.0 else 5)

    # blocks: ceil(duration / B), or more for the last answer's tail
    ids = [text.text_ids(a.text) for a in ep.answers]
    starts = [math.floor(a.start / bs) + 1 for a in ep.answers]
    assert starts == ([4, 7] if bs == 1.0 else [8, 14])  # the block after the speech's end
    ends = [s + -(-(len(i) + 1) // budget) for s, i in zip(starts, ids, strict=True)]
    assert tl.num_blocks == max(math.ceil(8.0 / bs - 1e-9), *ends)
    assert tl.prompt_ids == tuple(sysm.prompt_ids["default"])

    # text: silence everywhere but the answers, each cut into chunks of the budget from its start
    answer_blocks = {}
    for a_ids, start in zip(ids, starts, strict=True):
        seq = [*a_ids, tk.SILENCE]
        for c in range(-(-len(seq) // budget)):
            answer_blocks[start + c] = tuple(seq[c * budget : (c + 1) * budget])
    for k, block in enumerate(tl.blocks):
        assert block.content["text_out"] == answer_blocks.get(k, (tk.SILENCE,)), k
    speaking = {k for k in range(tl.num_blocks) if "user_speaking" in tl.blocks[k].flags}
    assert speaking and not speaking & set(answer_blocks)  # never a word while the user speaks
    assert tl.meta["flags"]["answer_start"] == starts
    assert tl.meta["flags"]["barge_in"] == [math.floor(6.6 / bs)]

    # actions: the fill (dummy action) in blocks with no acting step, else the resampled chunk
    spb = FPS * bs
    for k, block in enumerate(tl.blocks):
        groups = step_groups(k, action_seg.budget, spb)
        lo, hi = groups[0][0], groups[-1][1]
        if lo >= len(ep.acting) or not ep.acting[lo:hi].any():
            assert "action_out" not in block.content, k
            continue
        chunk = (
            action_chunk_1s(ep.actions, k)
            if bs == 1.0
            else action_chunk(ep.actions, k, action_seg.budget, spb)
        )
        if bs == 1.0:  # the general rule is the 2-step stride of the 20 Hz table
            np.testing.assert_allclose(chunk, action_chunk(ep.actions, k, 10, 20.0))
        assert list(block.content["action_out"]) == action.encode_chunk(action_seg, chunk), k
    assert "action_out" not in tl.blocks[0].content  # the first second: nobody acts yet
    after = math.floor(6.6 * FPS / spb) + 1  # the first block wholly after the barge-in
    assert all("action_out" not in b.content for b in tl.blocks[after:])

    # images: the frame before the block's actions, floor(k * B * fps)
    image = sysm.modality("image_front")
    seg = layout.segment("image_front")
    for k in (0, 3, tl.num_blocks - 1):
        i = min(math.floor(k * spb + 1e-9), len(ep.actions) - 1)
        frame = ep.frames["agentview_image"][i]
        assert (
            list(tl.blocks[k].content["image_front"]) == image.encode(seg, frame[None], block=k)[0]
        )

    # the built sequence: the labels exactly at the output segments' label positions
    full = sysm.sequence_builder(apply_history=False).build(tl)
    fill = sysm.fill_ids["action_out"]
    silence = sysm.token_ids.id(text_seg.expert, tk.SILENCE)
    for k, block in enumerate(tl.blocks):
        want = block.content.get("action_out")
        assert span_ids(full, k, "action_out") == (list(want) if want else fill)
        want_text = [silence if i == tk.SILENCE else i for i in block.content["text_out"]]
        assert span_ids(full, k, "text_out") == want_text
    batch = sysm.sequence_builder().build(tl)
    for b in (full, batch):
        labelled = set(torch.nonzero(b.labels[0] != IGNORE_INDEX).flatten().tolist())
        assert labelled == label_positions(b, layout)
        for p in labelled:  # a label is the next input id of its segment
            assert b.labels[0, p] == b.input_ids[0, p + 1]
    with torch.no_grad():
        loss = sysm.model.loss(sysm.model(**batch.model_inputs()), batch.labels)
    assert torch.isfinite(loss)


def test_streaming_audio_encoding_equals_the_whole_utterance() -> None:
    sysm = system("ellsa")
    ep, tl = tabletop("ellsa")
    streamed = torch.cat([b.content["speech_in"] for b in tl.blocks])
    frontend = sysm.modality("speech_in").frontend
    padded = np.zeros(tl.num_blocks * SR, np.float32)
    padded[: len(ep.audio)] = ep.audio
    whole = frontend.utterance_embeddings(padded, check=False)
    assert streamed.shape == whole.shape == (tl.num_blocks * 5, 64)
    torch.testing.assert_close(streamed, whole.detach(), atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("prompt", ["asr", "qa"])
def test_speech_only_episodes_use_the_speech_only_layout(prompt: str) -> None:
    sysm = system("ellsa")
    ep = speech_only_episode(prompt)
    tl = episode_timeline(ep, sysm)
    layout = sysm.layout_for("speech_only")
    assert tl.meta["layout"] == layout.name == "ellsa_1s_speech_only"
    assert [s.name for s in layout.segments] == ["speech_in", "image", "text_out", "action_out"]
    assert tl.prompt_ids == tuple(sysm.prompt_ids[prompt])
    assert tl.num_blocks == 4
    for block in tl.blocks:  # one empty image slot, the dummy action: both hold their fill
        assert set(block.content) == {"speech_in", "text_out"}
    assert tl.blocks[3].content["text_out"][0] != tk.SILENCE  # the transcript, after the speech
    builder = sysm.sequence_builder(mode="speech_only")
    batch = builder.build(tl)
    assert span_ids(batch, 0, "image") == []
    assert span_ids(batch, 3, "action_out") == sysm.fill_ids["action_out"]
    with torch.no_grad():
        loss = sysm.model.loss(sysm.model(**batch.model_inputs()), batch.labels)
    assert torch.isfinite(loss)


def test_unknown_prompt_and_missing_stream_are_named() -> None:
    sysm = system("ellsa")
    ep = speech_only_episode()
    ep.prompt = "dictation"
    with pytest.raises(TimelineError, match=r"asr/train/seed 5.*'dictation'.*'asr', 'default'"):
        episode_timeline(ep, sysm)
    ep = tabletop_episode()
    del ep.frames["robot0_eye_in_hand_image"]
    ep.cameras.pop("wrist")
    with pytest.raises(
        TimelineError,
        match=r"speaking_while_acting/train/seed 0: segment 'image_wrist'.*'robot0_eye_in_hand_image'",
    ):
        episode_timeline(ep, sysm)


def test_camera_roles_map_dataset_keys() -> None:
    """A LeRobot-style episode names its cameras by their roles; the frames are found by role."""
    sysm = system("ellsa")
    ep, a = tabletop("ellsa", 3.0)
    ported = tabletop_episode(duration=3.0)
    ported.frames = {
        "observation.images.image": ep.frames["agentview_image"],
        "observation.images.image2": ep.frames["robot0_eye_in_hand_image"],
    }
    ported.cameras = {"front": "observation.images.image", "wrist": "observation.images.image2"}
    b = episode_timeline(ported, sysm)
    for x, y in zip(a.blocks, b.blocks, strict=True):
        assert x.content["image_front"] == y.content["image_front"]
        assert x.content["image_wrist"] == y.content["image_wrist"]


def test_overlapping_answers_are_an_error_and_a_late_answer_extends_the_timeline() -> None:
    sysm = system("ellsa")
    ep = speech_only_episode()
    ep.answers.append(Answer("and again the same words", 2.0, "answer", reply_to=0))
    with pytest.raises(TimelineError, match=r"asr/train/seed 5: answers 0 .* and 1 .* overlap"):
        episode_timeline(ep, sysm)
    ep = speech_only_episode()
    ep.answers[0].start = 3.9  # answered in block 4 of a 4-block episode
    tl = episode_timeline(ep, sysm)
    n = -(-(len(sysm.modality("text_out").text_ids(ep.answers[0].text)) + 1) // 8)
    assert tl.num_blocks == 4 + n and tl.meta["episode_blocks"] == 4
    assert tl.blocks[-1].content["text_out"][-1] == tk.SILENCE


def test_training_example_gives_placeholders_and_gradients_to_the_adapter() -> None:
    sysm = system("ellsa")
    ep = tabletop("ellsa", 3.0)[0]
    ex = training_example(ep, sysm)
    tl = ex.timeline
    assert all(b.content["speech_in"] == 5 for b in tl.blocks)  # the segment's budget
    assert len(ex.inputs["speech_in"].blocks) == tl.num_blocks and not ex.inputs["speech_in"].frozen
    assert ex.inputs["speech_in"].blocks[0].shape == (SR,)
    placeholders = sysm.sequence_builder().build(tl)
    assert not placeholders.embeds and placeholders.embed_sources
    encoded = ex.encode(sysm)
    plain = tabletop("ellsa", 3.0)[1]
    for x, y in zip(encoded.blocks, plain.blocks, strict=True):
        torch.testing.assert_close(x.content["speech_in"], y.content["speech_in"])
        assert x.content["image_front"] == y.content["image_front"]
    frontend = sysm.modality("speech_in").frontend
    frontend.adapter.zero_grad()
    batch = sysm.sequence_builder().build(encoded)
    loss = sysm.model.loss(sysm.model(**batch.model_inputs()), batch.labels)
    loss.backward()
    grads = [p.grad for p in frontend.adapter.parameters()]
    assert all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads)
    assert all(p.grad is None for p in frontend.encoder.parameters())  # frozen
    sysm.model.zero_grad()
    frontend.adapter.zero_grad()


def test_plan_reads_only_the_interface() -> None:
    """The plan knows segments by their modality's hooks: sources, targets, fills."""
    sysm = system("ellsa")
    plan = plan_episode(tabletop_episode(duration=3.0), sysm)
    assert [(s.name, src.key, src.series) for s, _, src in plan.inputs] == [
        ("speech_in", "audio", False),
        ("image_front", "agentview_image", False),
        ("image_wrist", "robot0_eye_in_hand_image", False),
    ]
    assert [s.name for s, _, _ in plan.answers] == ["text_out"]
    assert [(s.name, src.key) for s, _, src, _ in plan.series] == [("action_out", "actions")]
    assert sorted(plan.series[0][3]) == plan.acting_blocks == [1, 2]


@pytest.fixture
def touch_system(monkeypatch):
    """examples/third_party_plugin registered by hand (its code unchanged), ellsa_touch built."""
    from sa_moe.build import build
    from sa_moe.conf import compose
    from sa_moe.registry import get_plugin_manager, reset_plugin_manager

    monkeypatch.syspath_prepend(str(EXAMPLE / "src"))
    reset_plugin_manager()
    import sa_moe_touch.plugin

    get_plugin_manager().register_plugin(sa_moe_touch.plugin, "touch", package="sa-moe-touch")
    try:
        cfg = compose(["experiment=ellsa_touch"])
        yield build(cfg, parts=("model", "tokenizers", "encoders", "modalities", "layout"))
    finally:
        reset_plugin_manager()
        for key in [k for k in sys.modules if k == "sa_moe_touch" or k.startswith("sa_moe_touch.")]:
            del sys.modules[key]


def test_third_party_touch_series_comes_from_the_observations(touch_system) -> None:
    ep = tabletop_episode(duration=3.0)
    T = len(ep.actions)
    rng = np.random.default_rng(3)
    ft = rng.normal(0, 5, (T, 5, 6)).astype(np.float32)  # 5 substeps per 20 Hz step = 100 Hz
    ep.observations = {"robot0_gripper_force_torque": ft}
    tl = episode_timeline(ep.validate(), touch_system)
    seg = touch_system.layout.segment("touch_in")
    touch = touch_system.modality(seg)
    # what the live loop hands block k: the readings after each step of block k - 1
    series = [ft[0:1], ft[1:21], ft[21:41]]
    touch.reset(1)
    for k, readings in enumerate(series):
        want = touch.encode(seg, readings.reshape(1, -1, 6), block=k)[0]
        assert tl.blocks[k].content["touch_in"].shape == (4, 48)
        torch.testing.assert_close(tl.blocks[k].content["touch_in"], want.detach())
    batch = touch_system.sequence_builder().build(tl)
    with torch.no_grad():
        loss = touch_system.model.loss(touch_system.model(**batch.model_inputs()), batch.labels)
    assert torch.isfinite(loss)
    del ep.observations["robot0_gripper_force_torque"]
    with pytest.raises(TimelineError, match="'touch_in'.*'robot0_gripper_force_torque'"):
        episode_timeline(ep, touch_system)


def test_a_live_session_runs_the_speech_only_layout() -> None:
    """What trains on the speech-only layout streams on it: ``system.for_mode``."""
    from sa_moe.runtime import BlockInput, DuplexSession

    sysm = system("ellsa")
    view = sysm.for_mode("speech_only")
    assert view.layout is sysm.layout_for("speech_only") and view.model is sysm.model
    assert sysm.for_mode("default") is sysm
    session = DuplexSession(view, task="asr", max_action_tokens=4)
    assert session.prompt == sysm.prompt_ids["asr"] and session.observation_keys == []
    out = session.step(BlockInput(speech_only_episode().audio[:SR], {}))
    assert set(out.items[0].outputs) == {"text_out", "action_out"}


@pytest.mark.parametrize("name", ["ellsa", "ellsa_sva"])
def test_history_mask_trains_every_block_as_the_incremental_session_sees_it(name: str) -> None:
    """One masked forward over the whole episode = the cached stream, block by block.

    The incremental session appends each block's rows to the KV cache and, after the block,
    evicts the rows its history windows no longer keep; a row's keys were computed while its own
    block's context was visible. ``mask_history`` keeps every row and restricts attention per
    block, so every row's logits must equal the cached stream's; and every block's action
    targets (the dummy fill too) are trained, where the dropped build keeps only the last two.
    """
    sysm = system(name)
    _, tl = tabletop(name)
    builder = sysm.sequence_builder(mask_history=True)
    masked = builder.build(tl)
    assert masked.attn_mask is not None
    assert masked.attn_mask.shape == (1, masked.length, masked.length)
    act = sorted(b for (_, b, seg) in masked.spans if seg == "action_out")
    assert act == list(range(tl.num_blocks))
    dropped = sysm.sequence_builder().build(tl)
    assert sorted(b for (_, b, seg) in dropped.spans if seg == "action_out") == [
        tl.num_blocks - 2,
        tl.num_blocks - 1,
    ]
    assert int((masked.labels != -100).sum()) > int((dropped.labels != -100).sum())

    def rows_by_position(batch, out) -> dict[int, torch.Tensor]:
        rows: dict[int, torch.Tensor] = {}
        for e, (expert, idx) in enumerate(zip(sysm.model.experts, out.index, strict=True)):
            pos = batch.position_ids.reshape(-1).index_select(0, idx)
            for p, v in zip(pos.tolist(), expert.logits(out.hidden_states[e]), strict=True):
                rows[p] = v
        return rows

    with torch.no_grad():
        full = rows_by_position(masked, sysm.model(**masked.model_inputs(), return_logits=False))
        cache, cached = sysm.model.new_cache(1), {}
        for k, ev in enumerate(tl.blocks):
            part = builder.block_rows(
                ev, k, int(cache.next_position[0]), prompt_ids=tl.prompt_ids if k == 0 else None
            )
            inputs = part.model_inputs() | part.cache_metadata()
            out = sysm.model(**inputs, cache=cache, return_logits=False)
            cached |= rows_by_position(part, out)
            cache.evict(lambda m, k=k: builder.policy.keep_rows(m, k + 1))
        assert sorted(cached) == sorted(full)
        worst = max(float((full[p] - cached[p]).abs().max()) for p in full)
        assert worst < 1e-4, worst
        # without the mask the rows would see what the session evicted: it matters
        loose_batch = sysm.sequence_builder(apply_history=False).build(tl)
        loose = rows_by_position(
            loose_batch, sysm.model(**loose_batch.model_inputs(), return_logits=False)
        )
        assert max(float((loose[p] - full[p]).abs().max()) for p in full) > 1e-3


def test_train_history_drop_trains_only_the_last_blocks_windowed_segments() -> None:
    """``train.history=drop`` (the shorter sequence) keeps the action targets of the last two
    blocks only; ``mask`` keeps every block's, on every row of the episode."""
    from sa_moe.train.data import training_builder

    sysm = system("ellsa")
    _, tl = tabletop("ellsa")
    masked = training_builder(sysm, None, "mask").build(tl)
    dropped = training_builder(sysm, None, "drop").build(tl)
    assert dropped.attn_mask is None and masked.attn_mask is not None
    tag = sysm.layout.tag("action_out")

    def action_targets(b) -> set[int]:
        on = (b.segment_ids[0] == tag) & (b.labels[0] != -100)
        return set(b.block_ids[0][on].tolist())

    assert action_targets(masked) == set(range(tl.num_blocks))
    assert action_targets(dropped) == {tl.num_blocks - 2, tl.num_blocks - 1}
    assert masked.length > dropped.length
