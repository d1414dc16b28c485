import pytest
import torch

from sa_moe.sequence import (
    EpisodeTimeline,
    SequenceBuilder,
    SequenceBuildError,
    layout_048s,
    layout_1s,
    text_blocks,
)

from .conftest import attach_dict, ev, from_parts, render, render_labels

E = lambda n: torch.randn(n, 8)  # noqa: E731 - speech encoder output [n, hidden]
DUMMY = [1900, 1901, 1902]  # dummy-action FAST ids, already in the action expert's vocabulary


def builder(layout, **kw):
    table = attach_dict(layout)
    return SequenceBuilder(layout, table, fill_ids={"action_out": DUMMY}, **kw), table


def test_golden_1s_default():
    lay = layout_1s()
    b, table = builder(lay)
    tl = EpisodeTimeline(
        [
            ev(speech=E(5), images={"image_front": [11, 12, 13], "image_wrist": [21, 22]},
                        action_ids=[1990, 1991]),
            ev(speech=E(5), images={"image_front": [14, 15, 16], "image_wrist": [23, 24]},
                        text_ids=[5, 6, 7], silence=True, action_ids=[1992, 1993, 1994]),
        ],
        prompt_ids=[101, 102],
    )  # fmt: skip
    batch = b.build(tl)
    assert render(batch, table) == [
        "S:<bop>", "S:101", "S:102", "S:<eop>",
        # block 0: the user speaks, the model is silent and acts
        "S:<bos>", "S:@", "S:@", "S:@", "S:@", "S:@", "S:<eos>",
        "A:<boi>", "A:11", "A:12", "A:13", "A:<eoi>",
        "A:<boi>", "A:21", "A:22", "A:<eoi>",
        "S:<bot>", "S:<silence>", "S:<eot>",
        "A:<boa>", "A:1990", "A:1991", "A:<eoa>",
        # block 1: the answer's last chunk ends with <silence>
        "S:<bos>", "S:@", "S:@", "S:@", "S:@", "S:@", "S:<eos>",
        "A:<boi>", "A:14", "A:15", "A:16", "A:<eoi>",
        "A:<boi>", "A:23", "A:24", "A:<eoi>",
        "S:<bot>", "S:5", "S:6", "S:7", "S:<silence>", "S:<eot>",
        "A:<boa>", "A:1992", "A:1993", "A:1994", "A:<eoa>",
    ]  # fmt: skip
    assert render_labels(batch, table) == [
        "-", "-", "-", "-",
        "-", "-", "-", "-", "-", "-", "-",
        "-", "-", "-", "-", "-",
        "-", "-", "-", "-",
        "<silence>", "<eot>", "-",
        "1990", "1991", "<eoa>", "-",
        "-", "-", "-", "-", "-", "-", "-",
        "-", "-", "-", "-", "-",
        "-", "-", "-", "-",
        "5", "6", "7", "<silence>", "<eot>", "-",
        "1992", "1993", "1994", "<eoa>", "-",
    ]  # fmt: skip
    assert batch.position_ids[0].tolist() == list(range(54))
    assert batch.block_ids[0].tolist() == [-1] * 4 + [0] * 23 + [1] * 27
    assert batch.spans[(0, 1, "text_out")] == (43, 49)
    assert batch.spans[(0, -1, "prompt")] == (0, 4)
    assert torch.equal(
        batch.embeds[0],
        torch.cat([tl.blocks[0].content["speech_in"], tl.blocks[1].content["speech_in"]]),
    )
    assert set(batch.embeds) == {0}


def test_golden_1s_speech_only():
    lay = layout_1s(mode="speech_only")
    b, table = builder(lay)
    # 9 answer ids + <silence> = 10 tokens: 8 in block 1, the rest in block 2 -> needs 3 blocks
    with pytest.raises(ValueError, match="does not fit in 2 blocks"):
        from_parts(2, answers=[(list(range(9)), 1)])
    tl = from_parts(
        3, speech=[5, 5, 0], answers=[([5, 6, 7, 8, 9, 10, 11, 12, 13], 1)], prompt_ids=[201]
    )
    batch = b.build(tl, upto_block=1)  # blocks 0 and 1
    assert render(batch, table) == [
        "S:<bop>", "S:201", "S:<eop>",
        "S:<bos>", "S:@", "S:@", "S:@", "S:@", "S:@", "S:<eos>",
        "A:<boi>", "A:<eoi>",
        "S:<bot>", "S:<silence>", "S:<eot>",
        "A:<boa>", "A:1900", "A:1901", "A:1902", "A:<eoa>",
        "S:<bos>", "S:@", "S:@", "S:@", "S:@", "S:@", "S:<eos>",
        "A:<boi>", "A:<eoi>",
        "S:<bot>", "S:5", "S:6", "S:7", "S:8", "S:9", "S:10", "S:11", "S:12", "S:<eot>",
        "A:<boa>", "A:1900", "A:1901", "A:1902", "A:<eoa>",
    ]  # fmt: skip
    labels = render_labels(batch, table)
    assert labels[12:20] == ["<silence>", "<eot>", "-", "1900", "1901", "1902", "<eoa>", "-"]
    assert labels[29:44] == ["5", "6", "7", "8", "9", "10", "11", "12", "<eot>", "-",
                             "1900", "1901", "1902", "<eoa>", "-"]  # fmt: skip
    assert batch.embed_sources and [s.count for s in batch.embed_sources] == [5, 5]
    assert batch.embeds == {}  # placeholder counts: the encoder fills them later
    last = b.build(tl)
    assert render(last, table)[-13:] == [
        "S:<bos>", "S:<eos>", "A:<boi>", "A:<eoi>",
        "S:<bot>", "S:13", "S:<silence>", "S:<eot>",
        "A:<boa>", "A:1900", "A:1901", "A:1902", "A:<eoa>",
    ]  # fmt: skip


def test_golden_048s_default_with_history_window():
    lay = layout_048s()
    b, table = builder(lay)
    tl = from_parts(
        3,
        speech=[E(2), E(2), E(1)],
        images={"image_front": [[11], [12], [13]], "image_wrist": [[21], [22], [23]]},
        answers=[([5, 6, 7, 8, 9], 1)],
        text_budget=4,
        actions=[[1990], [1991, 1992], [1993]],
        prompt_ids=[101],
    )
    batch = b.build(tl)  # windows relative to block 2: images/actions of block 0 are gone
    assert render(batch, table) == [
        "S:<bop>", "S:101", "S:<eop>",
        "S:<bos>", "S:@", "S:@", "S:<eos>",
        "S:<bot>", "S:<silence>", "S:<eot>",
        "S:<bos>", "S:@", "S:@", "S:<eos>",
        "A:<boi>", "A:12", "A:<eoi>", "A:<boi>", "A:22", "A:<eoi>",
        "S:<bot>", "S:5", "S:6", "S:7", "S:8", "S:<eot>",
        "A:<boa>", "A:1991", "A:1992", "A:<eoa>",
        "S:<bos>", "S:@", "S:<eos>",
        "A:<boi>", "A:13", "A:<eoi>", "A:<boi>", "A:23", "A:<eoi>",
        "S:<bot>", "S:9", "S:<silence>", "S:<eot>",
        "A:<boa>", "A:1993", "A:<eoa>",
    ]  # fmt: skip
    # positions are the full stream's: block 0 rows 7..9 (images) and 13..15 (action) were dropped
    assert batch.position_ids[0].tolist() == (
        [0, 1, 2] + [3, 4, 5, 6] + [13, 14, 15] + list(range(19, 39)) + list(range(39, 55))
    )
    full = SequenceBuilder(lay, table, apply_history=False).build(tl)
    assert full.length == 55 and full.position_ids[0].tolist() == list(range(55))
    kept = full.position_ids[0][torch.isin(full.position_ids[0], batch.position_ids[0])]
    assert torch.equal(full.input_ids[0][kept], batch.input_ids[0])
    assert torch.equal(full.labels[0][kept], batch.labels[0])
    assert torch.equal(batch.embeds[0], torch.cat([bl.content["speech_in"] for bl in tl.blocks]))


def test_golden_048s_speech_only():
    lay = layout_048s(mode="speech_only", prompt=False)
    b, table = builder(lay)
    tl = from_parts(2, speech=2, answers=[([5, 6, 7, 8], 0)], text_budget=4)
    batch = b.build(tl)
    assert render(batch, table) == [
        "S:<bos>", "S:@", "S:@", "S:<eos>", "A:<boi>", "A:<eoi>",
        "S:<bot>", "S:5", "S:6", "S:7", "S:8", "S:<eot>",
        "A:<boa>", "A:1900", "A:1901", "A:1902", "A:<eoa>",
        "S:<bos>", "S:@", "S:@", "S:<eos>", "A:<boi>", "A:<eoi>",
        "S:<bot>", "S:<silence>", "S:<eot>",
        "A:<boa>", "A:1900", "A:1901", "A:1902", "A:<eoa>",
    ]  # fmt: skip


def test_text_blocks_labelling():
    S = "<|silence|>"
    assert text_blocks([([1, 2, 3], 2)], 4, budget=2) == [(S,), (S,), (1, 2), (3, S)]
    # a multiple of the budget: the marker gets a block of its own
    assert text_blocks([([1, 2], 0)], 2, budget=2) == [(1, 2), (S,)]
    assert text_blocks([([7], 0), ([8, 9, 10], 2)], 5, budget=2) == [
        (7, S),
        (S,),
        (8, 9),
        (10, S),
        (S,),
    ]


def test_labels_exactly_on_output_targets():
    lay = layout_1s()
    b, table = builder(lay)
    tl = from_parts(
        4, speech=E(5), images={"image_front": [[1, 2]] * 4, "image_wrist": [[3]] * 4},
        answers=[(list(range(20, 30)), 1)], actions=[[1990, 1991]] * 4, prompt_ids=[9, 9],
    )  # fmt: skip
    batch = b.build(tl)
    expected = torch.full_like(batch.labels, -100)
    for (_, _, name), (s, e) in batch.spans.items():
        if lay.segment(name).is_output:  # start .. last content predict content .. end token
            expected[0, s : e - 1] = batch.input_ids[0, s + 1 : e]
    assert torch.equal(batch.labels, expected)
    n_targets = int((batch.labels != -100).sum())
    # kept outputs: text of blocks 0..3 (1+1, 8+1, 2+1+1, 1+1) + actions of blocks 2, 3 (3 + 3)
    assert n_targets == 2 + 9 + 4 + 2 + 3 + 3
    last = SequenceBuilder(lay, table, fill_ids={"action_out": [1]}, loss_blocks="last").build(tl)
    assert torch.equal(
        last.labels[last.block_ids != 3], torch.full_like(last.labels[last.block_ids != 3], -100)
    )
    assert int((last.labels != -100).sum()) == 2 + 3


def test_padding_left_and_right():
    lay = layout_1s(prompt=False)
    short = from_parts(1, speech=E(5), actions=[[1990]])
    long = from_parts(2, speech=E(3), answers=[([5], 0)], actions=[[1990], [1991]])
    right, _ = builder(lay)
    left, _ = builder(lay, padding_side="left")
    r, lft = right.build([short, long]), left.build([short, long])
    n0, n1 = 7 + 4 + 3 + 3, (5 + 4 + 4 + 3) + (5 + 4 + 3 + 3)
    assert r.length == lft.length == n1
    assert r.attention_mask[0].tolist() == [1] * n0 + [0] * (n1 - n0)
    assert lft.attention_mask[0].tolist() == [0] * (n1 - n0) + [1] * n0
    for k in (
        "input_ids",
        "expert_ids",
        "position_ids",
        "labels",
        "block_ids",
        "segment_ids",
        "embed_mask",
    ):
        a, c = getattr(r, k), getattr(lft, k)
        assert torch.equal(a[0, :n0], c[0, n1 - n0 :]), k
        assert torch.equal(a[1], c[1]), k
    assert r.labels[0, n0:].tolist() == [-100] * (n1 - n0)
    assert r.segment_ids[0, n0:].tolist() == [-1] * (n1 - n0)
    assert lft.spans[(0, 0, "text_out")] == tuple(x + n1 - n0 for x in r.spans[(0, 0, "text_out")])
    # embeddings in row-major order: item 0's block 0, then item 1's blocks 0 and 1
    want = torch.cat(
        [
            short.blocks[0].content["speech_in"],
            long.blocks[0].content["speech_in"],
            long.blocks[1].content["speech_in"],
        ]
    )
    assert torch.equal(r.embeds[0], want) and torch.equal(lft.embeds[0], want)
    assert int(r.embed_mask.sum()) == want.shape[0]


def test_prefix_of_ends_at_the_decoders_start_token():
    lay = layout_1s()
    b, table = builder(lay)
    tl = from_parts(2, speech=5, actions=[[1990], [1991]], prompt_ids=[9])
    p = b.build(tl, prefix_of="text_out")
    assert render(p, table)[-5:] == ["A:<boi>", "A:<eoi>", "A:<boi>", "A:<eoi>", "S:<bot>"]
    assert p.labels[0, -1] == -100 and (0, 1, "action_out") not in p.spans
    full = b.build(tl)
    assert torch.equal(full.input_ids[0, : p.length], p.input_ids[0])


def test_bad_timelines_raise_clear_errors():
    lay = layout_1s()
    b, table = builder(lay)
    with pytest.raises(
        SequenceBuildError, match=r"block 0 segment 'text_out': 9 tokens exceed the budget of 8"
    ):
        b.build(EpisodeTimeline([ev(speech=5, text_ids=range(8), silence=True)]))
    with pytest.raises(SequenceBuildError, match=r"6 embeddings exceed the budget of 5"):
        b.build(EpisodeTimeline([ev(speech=E(6))]))
    with pytest.raises(SequenceBuildError, match=r"unknown segment\(s\) \['image_left'\]"):
        b.build(EpisodeTimeline([ev(speech=5, images={"image_left": [1]})]))
    so = SequenceBuilder(lay.with_mode("speech_only"), table, fill_ids={"action_out": DUMMY})
    with pytest.raises(SequenceBuildError, match="inactive in mode 'speech_only'"):
        so.build(EpisodeTimeline([ev(speech=5, images={"image_front": [1]})]))
    nofill = SequenceBuilder(lay, table)
    with pytest.raises(SequenceBuildError, match=r"no fill_ids\['action_out'\]"):
        nofill.build(EpisodeTimeline([ev(speech=5)]))
    with pytest.raises(SequenceBuildError, match="upto_block 3 outside timeline 0's blocks 0..0"):
        b.build(EpisodeTimeline([ev(speech=5, action_ids=[1])]), upto_block=3)
    mixed = [EpisodeTimeline([ev(speech=E(2), action_ids=[1])]),
             EpisodeTimeline([ev(speech=2, action_ids=[1])])]  # fmt: skip
    with pytest.raises(SequenceBuildError, match="placeholder counts"):
        b.build(mixed)
    with pytest.raises(SequenceBuildError, match="has prompt_ids but layout"):
        SequenceBuilder(lay.without_prompt(), table, fill_ids={"action_out": DUMMY}).build(
            EpisodeTimeline([ev(speech=5)], prompt_ids=[1])
        )


def test_image_id_offset_maps_raw_codes():
    lay = layout_1s(prompt=False).with_experts({})
    cfg = lay.to_config()
    for s in cfg["segments"]:
        if s["modality"] == "image":
            s["id_offset"] = 1000
    from sa_moe.sequence import TimeBlockLayout

    lay = TimeBlockLayout.from_config(cfg)
    b, table = builder(lay)
    batch = b.build(EpisodeTimeline([ev(speech=0, images={"image_front": [0, 7]}, action_ids=[5])]))
    assert render(batch, table)[2:6] == ["A:<boi>", "A:1000", "A:1007", "A:<eoi>"]


def test_block_rows_equal_the_full_streams_columns():
    lay = layout_1s()
    b, table = builder(lay)
    tl = from_parts(
        3, speech=[E(5), E(5), E(4)], images={"image_front": [[1, 2]] * 3, "image_wrist": [[3]] * 3},
        answers=[([5, 6], 1)], actions=[[1990], [1991, 1992], [1993]], prompt_ids=[9, 8],
    )  # fmt: skip
    full = SequenceBuilder(lay, table, apply_history=False).build(tl)
    fields = (
        "input_ids",
        "expert_ids",
        "position_ids",
        "embed_mask",
        "labels",
        "block_ids",
        "segment_ids",
    )
    for k in range(3):
        first = full.spans[(0, -1, "prompt")] if k == 0 else full.spans[(0, k, "speech_in")]
        end = full.spans[(0, k, "text_out")][0] + 1  # through <|text_start|>
        rows = b.block_rows(
            tl.blocks[k],
            k,
            first[0],
            prompt_ids=tl.prompt_ids if k == 0 else None,
            stop_at="text_out",
        )
        for f in fields:
            want = getattr(full, f)[:, first[0] : end].clone()
            if f == "labels":
                want[0, -1] = -100  # the prefix ends at <|text_start|>: nothing follows it yet
            assert torch.equal(getattr(rows, f), want), (k, f)
        assert torch.equal(rows.embeds[0], tl.blocks[k].content["speech_in"])
        whole = b.block_rows(
            tl.blocks[k], k, first[0], stop_at=None, prompt_ids=tl.prompt_ids if k == 0 else None
        )
        stop = full.spans[(0, k, "action_out")][1]
        assert torch.equal(whole.input_ids, full.input_ids[:, first[0] : stop])
        assert torch.equal(whole.labels, full.labels[:, first[0] : stop])


def test_speech_only_question_image_stays_in_context():
    """Context-grounded VQA in speech-only mode: the image of block 0 is never evicted."""
    lay = layout_1s(mode="speech_only")
    b, table = builder(lay)
    tl = from_parts(
        6,
        speech=5,
        images={"image": [[31, 32, 33]] + [None] * 5},
        answers=[(list(range(40, 50)), 3)],
    )
    batch = b.build(tl)
    s, e = batch.spans[(0, 0, "image")]
    assert render(batch, table)[s:e] == ["A:<boi>", "A:31", "A:32", "A:33", "A:<eoi>"]
    assert {blk for (_, blk, n) in batch.spans if n == "action_out"} == set(range(6))
    assert (
        batch.length
        == SequenceBuilder(lay, table, fill_ids={"action_out": DUMMY}, apply_history=False)
        .build(tl)
        .length
    )
    with pytest.raises(SequenceBuildError, match="inactive in mode 'speech_only'"):
        b.build(EpisodeTimeline([ev(speech=5, action_ids=[1990])]))
