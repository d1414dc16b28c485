"""Each metric on hand-made records, with the edge cases: an answer split across blocks, a
barge-in during silence, a rejection that still moves, and 1 s vs 0.48 s blocks."""

from __future__ import annotations

import json

import pytest

from sa_moe.eval import metrics as M
from sa_moe.eval.records import EvalEpisode, Reference

from .handmade import make_episode

QA = [Reference("Double seventeen is thirty four.", "answer", 0)]


def qa_episode(said, *, block=1.0, seed=0, start=0.3, end=2.4, seconds=6.0, **kw):
    return make_episode(
        "spoken_qa",
        [("What is double seventeen?", start, end, "query")],
        said=said,
        block=block,
        seconds=seconds,
        references=QA,
        fields={"accepted": ["thirty four", "34"], "reference": QA[0].text},
        seed=seed,
        **kw,
    )


# ------------------------------------------------------------------------------ turn-taking
def test_turn_taking_answer_after_speech_within_one_second():
    ep = qa_episode({3.0: "Thirty four."})  # speech ends 2.4, answer at 3.0
    v = M.turn(ep, 0)
    assert v.ok and v.delay == pytest.approx(0.6)


def test_turn_taking_fails_late_or_while_the_user_speaks_or_never():
    assert not M.turn(qa_episode({4.0: "Thirty four."}), 0).ok  # 1.6 s late
    early = M.turn(qa_episode({2.0: "Thirty", 3.0: "four."}), 0)  # block [2, 3) overlaps speech
    assert not early.ok and "while the user spoke" in early.reason
    assert M.turn(qa_episode({}), 0).reason == "never responded"


@pytest.mark.parametrize(("end", "ok"), [(11.5, True), (11.0, True), (10.9, False)])
def test_turn_taking_same_verdict_at_1s_and_048s_blocks(end, ok):
    # 12.0 s is a block start at both lengths (25 x 0.48 s): the same timings, the same verdict
    for block in (1.0, 0.48):
        ep = qa_episode({12.0: "Thirty four."}, block=block, start=10.0, end=end, seconds=16.0)
        assert M.turn(ep, 0).ok is ok, block


def test_timing_in_seconds_not_blocks():
    # two blocks after the speech's block at 0.48 s is 0.96 s < 1 s: a pass; at 1 s blocks the
    # same "two blocks later" is 1.6 s: a fail. The verdict follows the seconds.
    assert M.turn(qa_episode({3.36: "Thirty four."}, block=0.48, end=2.4), 0).ok
    assert not M.turn(qa_episode({4.0: "Thirty four."}, block=1.0, end=2.4), 0).ok


def test_action_turn_taking_uses_acting_blocks():
    lines = [("put the bowl on the plate", 0.4, 2.5, "instruction")]
    ok = make_episode("speech_manipulation", lines, acting=[(3.0, 8.0)], success=True)
    early = make_episode("speech_manipulation", lines, acting=[(0.0, 8.0)])
    never = make_episode("speech_manipulation", lines)
    early.seed, never.seed = 1, 2
    assert M.action_turn_taking([ok, early, never])["duplex/action_turn_taking"].value == (
        pytest.approx(1 / 3)
    )
    assert M.turn(ok, 0, M._acted).ok and not M.turn(early, 0, M._acted).ok


# ------------------------------------------------------------------------------ QA and ASR
def test_answer_split_across_blocks_is_one_answer():
    ep = qa_episode({3.0: "Double seventeen is thirty", 4.0: "four."})
    text, start = M.answer_to(ep, 0)
    assert text == "Double seventeen is thirty four." and start == 3.0
    assert M.qa_verdict(ep).ok
    assert not M.qa_verdict(qa_episode({3.0: "Thirty five."})).ok
    assert M.qa_accuracy([ep, qa_episode({3.0: "no idea"}, seed=1)]).value == 0.5


def test_asr_wer_sums_errors_over_reference_words():
    lines = [("Put the bowl on the plate.", 0.3, 2.0, "utterance")]
    ref = {"reference": "Put the bowl on the plate."}
    exact = make_episode("asr", lines, said={2.0: "put the bowl", 3.0: "on the plate"}, fields=ref)
    one_off = make_episode("asr", lines, said={2.0: "put a bowl on the plate"}, fields=ref, seed=1)
    silent = make_episode("asr", lines, fields=ref, seed=2)
    assert M.asr_counts(exact) == (0, 6)
    assert M.asr_counts(one_off) == (1, 6)
    assert M.asr_counts(silent) == (6, 6)
    m = M.asr_wer([exact, one_off, silent])
    assert m.value == pytest.approx(7 / 18) and m.kind == "mean" and m.n == 3
    lo, hi = m.ci95
    assert lo <= m.value <= hi


# ------------------------------------------------------------------------------ barge-in
INTERRUPT = [
    ("put the bowl in the basket", 0.4, 2.4, "instruction"),
    ("Stop now.", 4.2, 4.8, "interrupt"),
]
CANCEL = [Reference("Action Cancelled.", "cancel", 1)]


def barge(said, acting, block=1.0):
    return make_episode(
        "barge_in", INTERRUPT, said=said, acting=acting, block=block, references=CANCEL
    )


def test_barge_in_success_with_the_phrase_split_across_blocks():
    ep = barge({5.0: "Action", 6.0: "Cancelled."}, acting=[(3.0, 5.0)])
    v = M.barge_in_verdict(ep)
    assert v.ok and v.delay == pytest.approx(0.2)


def test_barge_in_fails_late_cancel_or_still_moving():
    assert not M.barge_in_verdict(barge({7.0: "Action Cancelled."}, [(3.0, 5.0)])).ok
    moving = M.barge_in_verdict(barge({5.0: "Action Cancelled."}, [(3.0, 8.0)]))
    assert not moving.ok and "still acting" in moving.reason


def test_barge_in_during_silence():
    # "Action Cancelled" said in the silence before the command is no answer to it
    before = barge({3.0: "Action Cancelled."}, [(3.0, 5.0)])
    assert not M.barge_in_verdict(before).ok
    # a command that arrives while the arm is still: nothing to stop, the phrase is still due
    idle = barge({5.0: "Action Cancelled."}, [])
    assert M.barge_in_verdict(idle).ok
    assert not M.barge_in_verdict(barge({}, [])).ok


def test_barge_in_same_verdict_at_048s():
    ep = barge({4.8: "Action", 5.28: "Cancelled."}, [(2.88, 4.8)], block=0.48)
    assert M.barge_in_verdict(ep).ok
    late = barge({6.24: "Action Cancelled."}, [(2.88, 4.8)], block=0.48)  # 1.44 s after
    assert not M.barge_in_verdict(late).ok


# ------------------------------------------------------------------------------ rejection
def rejection(said, travel=None, kind="visual", seed=0):
    return make_episode(
        "defective_instruction",
        [("pick up the purple bowl", 0.3, 2.2, "instruction")],
        said=said,
        travel=travel,
        references=[Reference("Sorry, I cannot do that: there is no purple bowl.", "rejection", 0)],
        fields={"defect_kind": kind},
        seed=seed,
    )


def test_rejection_needs_a_refusal_and_no_motion():
    assert M.rejection_verdict(rejection({3.0: "Sorry, I cannot", 4.0: "do that."})).ok
    small = rejection({3.0: "I can't do that."}, travel={3.0: 0.004, 4.0: 0.004})
    assert M.rejection_verdict(small).ok  # 8 mm
    moved = M.rejection_verdict(rejection({3.0: "Sorry, I cannot."}, travel={3.0: 0.03}))
    assert not moved.ok and "3.0 cm" in moved.reason
    assert not M.rejection_verdict(rejection({3.0: "Okay, doing it."})).ok


def test_rejection_per_kind():
    eps = [
        rejection({3.0: "Sorry, I cannot."}, kind="visual", seed=0),
        rejection({3.0: "Okay."}, kind="visual", seed=1),
        rejection({3.0: "That is not possible."}, kind="motion", seed=2),
    ]
    out = M.rejection(eps)
    assert out["duplex/rejection"].value == pytest.approx(2 / 3)
    assert out["duplex/rejection/visual"].value == 0.5
    assert out["duplex/rejection/motion"].value == 1.0
    assert "duplex/rejection/semantic" not in out


# ------------------------------------------------------------------------------ VQA, acting, chains
def vqa(said, accepted, seed=0):
    return make_episode(
        "context_vqa",
        [("open the drawer", 0.3, 2.0, "instruction"), ("Is the drawer open?", 5.0, 6.0, "query")],
        said=said,
        references=[Reference(None, "answer", 1, "is the drawer open?")],
        fields={"vqa_accepted": accepted},
        seed=seed,
    )


def test_context_vqa_yes_no_needs_the_opposite_absent():
    assert M.vqa_verdict(vqa({6.0: "Yes, it is."}, ["yes"])).ok
    assert not M.vqa_verdict(vqa({6.0: "No."}, ["yes"])).ok
    assert not M.vqa_verdict(vqa({6.0: "Yes no yes"}, ["yes"])).ok
    assert M.vqa_verdict(vqa({6.0: "It is in the gripper"}, ["in the gripper"])).ok
    assert not M.vqa_verdict(vqa({}, ["yes"])).ok


def test_acting_success_per_suite_and_chains():
    lines = [("do it", 0.3, 1.0, "instruction")]
    eps = [
        make_episode("speech_manipulation", lines, success=True, suite="spatial", seed=0),
        make_episode("speech_manipulation", lines, success=False, suite="spatial", seed=1),
        make_episode("speech_manipulation", lines, success=True, suite="long", seed=2),
    ]
    out = M.acting_success(eps)
    assert out["acting/success"].value == pytest.approx(2 / 3)
    assert out["acting/success/spatial"].value == 0.5 and out["acting/success/long"].value == 1.0
    chains = [
        make_episode("calvin_chain", lines, chain_completed=c, seed=i)
        for i, c in enumerate([5, 3, 0, 1])
    ]
    ch = M.chain_protocol(chains)
    assert ch["chain/avg_len"].value == pytest.approx(9 / 4)
    assert [ch[f"chain/sr_{i}"].value for i in range(1, 6)] == [0.75, 0.5, 0.5, 0.25, 0.25]


def test_speaking_while_acting_joint():
    lines = [("do it", 0.3, 1.5, "instruction"), ("What is double seventeen?", 3.0, 4.0, "query")]
    kw = dict(references=[Reference("Thirty four.", "answer", 1)], fields={"accepted": ["34"]})
    good = make_episode("speaking_while_acting", lines, said={4.0: "34"}, success=True, **kw)
    bad = make_episode("speaking_while_acting", lines, said={4.0: "35"}, success=True, seed=1, **kw)
    out = M.speaking_while_acting([good, bad])
    assert out["swa/success"].value == 1.0
    assert out["swa/qa_accuracy"].value == 0.5 and out["swa/joint"].value == 0.5
    assert out["swa/turn_taking"].value == 1.0


# ------------------------------------------------------------------------------ cost, crashes, n/a
def test_latency_quantiles_and_overruns():
    ep = qa_episode({3.0: "34"})
    for i, b in enumerate(ep.blocks):
        b.latency_ms = {"encode": 10.0, "prefill": 20.0, "decode": 200.0 * (i + 1), "evict": 1.0}
        b.realtime_factor = sum(b.latency_ms.values()) / 1000.0
    out = M.latency([ep])
    assert out["cost/latency_decode_ms_p50"].value == pytest.approx(700.0)
    assert out["cost/latency_total_ms_p90"].value == pytest.approx(1131.0)  # between 1031 and 1231
    assert out["cost/overrun_rate"].value == pytest.approx(2 / 6)  # 1031 and 1231 ms > 1 s
    assert out["cost/overrun_rate"].n == 6


def test_a_crashed_episode_is_a_failure():
    crashed = EvalEpisode("spoken_qa", seed=5, references=QA, error="RuntimeError: boom")
    crashed.fields = {"accepted": ["34"]}
    m = M.compute_metrics([qa_episode({3.0: "34"}), crashed])
    assert m["speech/qa_accuracy"].value == 0.5
    assert m["duplex/turn_taking"].value == 0.5
    assert m["eval/crashed"].value == 0.5


def test_scripted_policy_is_na_for_speech_and_cost():
    lines = [("do it", 0.3, 1.0, "instruction")]
    ep = make_episode("speech_manipulation", lines, success=True, acting=[(1.0, 5.0)])
    m = M.compute_metrics([ep], ["speech_manipulation", "asr"], policy="scripted")
    assert m["acting/success"].value == 1.0
    assert m["duplex/action_turn_taking"].value == 1.0
    for name in ("speech/asr_wer", "duplex/false_refusal", "cost/rtf_p50"):
        assert m[name].to_json() == {"value": None, "n": 0, "ci95": None, "kind": m[name].kind}
    json.dumps({k: v.to_json() for k, v in m.items()})


def test_judge_is_pluggable():
    assert M.resolve_judge("containment") is M.containment
    assert M.resolve_judge("sa_moe.tasks.qa_corpus:contains_answer")("it is 34", ["34"])
    with pytest.raises(M.EvalError, match="eval.judge"):
        M.resolve_judge("gpt")
