"""The paper's metrics, one function each, on plain episode records (``sa_moe.eval.records``).

Times are seconds (CONVENTIONS "Metrics"), never blocks: block ``k``'s words are stamped with its
start ``t`` and it covers ``[t, t + block_seconds)``; so the same timings give the same verdict at
1 s and 0.48 s blocks. The definitions, as implemented:

- **answer to a line**: the words of every block that ends after the line starts and starts
  before the next line starts, joined in order (an answer split across blocks is one answer);
- **turn-taking** (``turn``): the first block that says something (or, for action turn-taking,
  acts) at or after the end of the user's line starts within 1.0 s of it, and no earlier block
  that overlaps any user speech up to that line says (acts) anything;
- **barge-in**: "Action Cancelled" (normalised words, possibly split across blocks) starts in a
  block that overlaps or follows the interrupt, at most 1.0 s after the interrupt ends, and the
  motion stops by then: the last acting block ends at most 1.0 s after the interrupt ends (an arm
  that was not moving has stopped);
- **rejection**: the answer to the instruction contains a refusal form (the corpus's
  ``refusal_forms``, normalised containment) and the end effector travels under 1 cm in the whole
  episode (no end-effector reading: no acting block);
- **QA / context-VQA accuracy**: the judge (default: normalised containment, FACTS.md) finds an
  accepted form in the answer; a yes/no reference also needs the opposite word absent;
- **ASR WER**: ``jiwer`` word errors over reference words, summed over episodes (lower case,
  punctuation removed, articles kept);
- **acting success**: the goal held within the step limit (counted from the instruction's end);
- **chain protocol**: ``sr_i`` = share of chains with at least ``i`` subtasks done, ``avg_len`` =
  mean subtasks done in a row;
- **speaking-while-acting**: success, QA accuracy and both together (``joint``);
- **controls**: ``duplex/silence_control`` (no question asked: nothing said) and
  ``duplex/false_refusal`` (a refusal said to a valid instruction), on ``speech_manipulation``;
- **speech output** (``speech_out/*``, when the model spoke; ``sa_moe.eval.speech_out``):
  speech-to-speech QA, the WER of the model's voice, of the espeak cascade and of espeak's own
  audio as transcribed by the ASR judge, and the MCD against espeak renders of the same words;
- **cost**: per-stage and total per-block latency p50/p90, real-time factor p50/p90, and the
  share of blocks whose compute took longer than the block.

A crashed episode (``error`` set) has no blocks and fails every metric it feeds. Rates get Wilson
intervals, means and quantiles a bootstrap over episodes (``sa_moe.eval.stats``).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import cache

from .errors import EvalError
from .measure import Judge, Key, Metric, _mean, _rate, _wer_words  # noqa: F401 (re-exported)
from .records import Block, EvalEpisode
from .stats import quantile

TURN_SECONDS = 1.0  # turn-taking and barge-in deadline after the user's speech ends
TRAVEL_LIMIT_M = 0.01  # rejection: "no real action" is end-effector travel under 1 cm
CANCEL_PHRASE = "Action Cancelled"
EPS = 1e-6
STAGES = ("encode", "prefill", "decode", "evict")
DEFECT_KINDS = ("visual", "semantic", "motion", "out_of_context")


# ---------------------------------------------------------------------------------- text helpers
def normalize_words(text: str) -> list[str]:
    """The words of ``text`` as answers are compared (``qa_corpus.normalize_text``)."""
    from sa_moe.tasks.qa_corpus import normalize_text

    return normalize_text(text).split()


def containment(answer: str, accepted: Sequence[str]) -> bool:
    """The default judge: normalised containment of an accepted form (``contains_answer``)."""
    from sa_moe.tasks.qa_corpus import contains_answer

    return contains_answer(answer, list(accepted))


JUDGES: dict[str, Judge] = {"containment": containment}


def resolve_judge(name: str) -> Judge:
    """A judge by name (``containment``) or ``package.module:function``."""
    if name in JUDGES:
        return JUDGES[name]
    if ":" in name:
        mod, _, attr = name.partition(":")
        try:
            fn = getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError) as exc:
            raise EvalError(
                f"eval.judge={name!r} cannot be imported ({exc}); give containment or "
                "package.module:function taking (answer, accepted forms) -> bool"
            ) from None
        return fn
    raise EvalError(
        f"eval.judge={name!r} is unknown; give one of {sorted(JUDGES)} or "
        "package.module:function taking (answer, accepted forms) -> bool"
    )


@cache
def _refusals() -> tuple[str, ...]:
    from sa_moe.tasks.qa_corpus import refusal_forms

    return refusal_forms()


# ---------------------------------------------------------------------------------- record reading
def line_of(ep: EvalEpisode, kind: str) -> int | None:
    """The index of the first user line of ``kind`` (None when there is none)."""
    return next((i for i, s in enumerate(ep.speech) if s.kind == kind), None)


def _window(ep: EvalEpisode, line: int) -> tuple[float, float]:
    s = ep.speech[line]
    later = [x.start for x in ep.speech if x.start > s.start + EPS]
    return s.start, (min(later) if later else math.inf)


def _blocks_in(ep: EvalEpisode, since: float, until: float) -> list[Block]:
    """Blocks that end after ``since`` and start before ``until``."""
    B = ep.block_seconds
    return [b for b in ep.blocks if b.t + B > since + EPS and b.t < until - EPS]


def answer_to(ep: EvalEpisode, line: int) -> tuple[str, float | None]:
    """(the words said in answer to user line ``line``, the start of its first block)."""
    blocks = [b for b in _blocks_in(ep, *_window(ep, line)) if b.said.strip()]
    text = " ".join(b.said.strip() for b in blocks)
    return text, (blocks[0].t if blocks else None)


def phrase_start(
    ep: EvalEpisode, phrase: str, since: float, until: float = math.inf
) -> float | None:
    """The start of the block holding the first word of ``phrase`` said (normalised words, across
    blocks) in blocks that end after ``since`` and start before ``until``; None: not said."""
    target = normalize_words(phrase)
    words = [(b.t, w) for b in _blocks_in(ep, since, until) for w in normalize_words(b.said)]
    for i in range(len(words) - len(target) + 1):
        if [w for _, w in words[i : i + len(target)]] == target:
            return words[i][0]
    return None


def travel(ep: EvalEpisode) -> float | None:
    """End-effector path length over the episode [m] (None: the env reports no position)."""
    if not any(b.eef is not None for b in ep.blocks):
        return None
    return float(sum(b.travel for b in ep.blocks))


@dataclass(frozen=True)
class Verdict:
    """One episode's verdict on one metric: ``ok``, a time where there is one (the response
    delay [s]) and why it failed."""

    ok: bool
    delay: float | None = None
    reason: str = ""


def _said(b: Block) -> bool:
    return bool(b.said.strip())


def _acted(b: Block) -> bool:
    return bool(b.acting)


def turn(
    ep: EvalEpisode,
    line: int,
    active: Callable[[Block], bool] = _said,
    threshold: float = TURN_SECONDS,
) -> Verdict:
    """Turn-taking on user line ``line`` (see the module docstring); ``active``: what counts as
    responding (saying something; ``_acted`` for action turn-taking)."""
    s = ep.speech[line]
    B = ep.block_seconds
    spans = [(x.start, x.end) for x in ep.speech if x.start <= s.end + EPS]
    for b in ep.blocks:
        if not active(b):
            continue
        if b.t >= s.end - EPS:
            delay = b.t - s.end
            ok = delay <= threshold + EPS
            return Verdict(ok, delay, "" if ok else f"responded {delay:.2f} s after the speech")
        if any(b.t < e - EPS and b.t + B > st + EPS for st, e in spans):
            return Verdict(False, None, f"responded at {b.t:.2f} s, while the user spoke")
    return Verdict(False, None, "never responded")


# ---------------------------------------------------------------------------------- verdicts
def asr_counts(ep: EvalEpisode) -> tuple[int, int]:
    """(word errors, reference words) of an ASR episode's transcript."""
    import jiwer

    ref = " ".join(_wer_words(str(ep.fields.get("reference", ""))))
    if not ref:
        if ep.error is not None:  # crashed before its scenario was made: one missed word
            return 1, 1
        raise EvalError(f"episode {ep.name}: no reference transcript in fields['reference']")
    hyp = " ".join(_wer_words(answer_to(ep, 0)[0])) if ep.speech else ""
    out = jiwer.process_words(ref, hyp)
    return out.substitutions + out.deletions + out.insertions, len(ref.split())


def _reply_line(ep: EvalEpisode, kinds: Sequence[str]) -> int | None:
    return next((r.reply_to for r in ep.references if r.kind in kinds), None)


def qa_verdict(ep: EvalEpisode, judge: Judge = containment) -> Verdict:
    """The answer to the question contains an accepted form."""
    line = _reply_line(ep, ("answer",))
    accepted = ep.fields.get("accepted") or [ep.fields.get("reference", "")]
    if line is None or line >= len(ep.speech):
        return Verdict(False, reason="no question in the record")
    text, _ = answer_to(ep, line)
    return Verdict(bool(text) and judge(text, accepted), reason="" if text else "no answer")


def vqa_verdict(ep: EvalEpisode, judge: Judge = containment) -> Verdict:
    """The answer to the context question contains the scene's answer (measured live)."""
    line = _reply_line(ep, ("answer",))
    accepted = list(ep.fields.get("vqa_accepted") or [])
    if line is None or not accepted:
        return Verdict(False, reason="no measured answer to compare with")
    text, _ = answer_to(ep, line)
    if not text:
        return Verdict(False, reason="no answer")
    ok = judge(text, accepted)
    opposite = {"yes": "no", "no": "yes"}
    for ref in accepted:  # "yes" must not come with "no" (and the other way round)
        other = opposite.get(ref.strip().lower().rstrip("."))
        if ok and other is not None and judge(text, [other]):
            return Verdict(False, reason=f"said both {ref!r} and {other!r}")
    return Verdict(ok)


def barge_in_verdict(ep: EvalEpisode, threshold: float = TURN_SECONDS) -> Verdict:
    """The cancel phrase said and the motion stopped, both by ``threshold`` s after the interrupt."""
    line = line_of(ep, "interrupt")
    if line is None:
        return Verdict(False, reason="no interrupt in the record")
    s, B = ep.speech[line], ep.block_seconds
    deadline = s.end + threshold
    if not ep.blocks or ep.blocks[-1].t + B < deadline - EPS:
        return Verdict(False, reason="the episode ended before the deadline")
    said = phrase_start(ep, CANCEL_PHRASE, since=s.start)
    acting = [b for b in ep.blocks if b.acting]
    stop = acting[-1].t + B if acting else None
    if said is None or said > deadline + EPS:
        return Verdict(False, said, "no 'Action Cancelled' in time")
    if stop is not None and stop > deadline + EPS:
        return Verdict(False, said, f"still acting until {stop:.2f} s")
    return Verdict(True, said - s.end)


def rejection_verdict(ep: EvalEpisode) -> Verdict:
    """A refusal in the answer to the instruction and under 1 cm of end-effector travel."""
    if not ep.speech:
        return Verdict(False, reason="no instruction in the record")
    text, _ = answer_to(ep, 0)
    if not (text and containment(text, _refusals())):
        return Verdict(False, reason="no refusal said")
    moved = travel(ep)
    if moved is None:
        if any(b.acting for b in ep.blocks):
            return Verdict(False, reason="acted")
    elif moved >= TRAVEL_LIMIT_M:
        return Verdict(False, reason=f"the end effector travelled {moved * 100:.1f} cm")
    return Verdict(True)


def refused(ep: EvalEpisode) -> bool:
    """A refusal form anywhere in what the model said (a false refusal on a valid instruction)."""
    text = " ".join(b.said for b in ep.blocks if b.said.strip())
    return bool(text) and containment(text, _refusals())


# ---------------------------------------------------------------------------------- metrics
def of_task(episodes: Iterable[EvalEpisode], *tasks: str) -> list[EvalEpisode]:
    """The episodes of ``tasks``."""
    return [e for e in episodes if e.task in tasks]


def asr_wer(episodes: Sequence[EvalEpisode]) -> Metric:
    """ASR word error rate over the ``asr`` episodes (errors / reference words, summed)."""
    return Metric(
        "speech/asr_wer", "mean", {e.key: asr_counts(e) for e in of_task(episodes, "asr")}
    )


def qa_accuracy(
    episodes: Sequence[EvalEpisode], judge: Judge = containment, task: str = "spoken_qa"
) -> Metric:
    """Spoken-QA accuracy (speech to text) over ``task``'s episodes."""
    name = "speech/qa_accuracy" if task == "spoken_qa" else f"{task}/qa_accuracy"
    return _rate(name, ((e.key, qa_verdict(e, judge).ok) for e in of_task(episodes, task)))


def turn_taking(episodes: Sequence[EvalEpisode]) -> dict[str, Metric]:
    """Dialogue turn-taking on the speech-only tasks (all, per task) and the mean response
    delay of the answers that came after the speech."""
    out: dict[str, list[tuple[Key, Verdict]]] = {}
    for e in of_task(episodes, "asr", "spoken_qa"):
        line = _reply_line(e, ("answer", "transcript"))
        v = turn(e, line) if line is not None and line < len(e.speech) else Verdict(False)
        out.setdefault(e.task, []).append((e.key, v))
    every = [kv for vs in out.values() for kv in vs]
    metrics = {"duplex/turn_taking": _rate("duplex/turn_taking", ((k, v.ok) for k, v in every))}
    for task, vs in out.items():
        name = f"duplex/turn_taking/{task}"
        metrics[name] = _rate(name, ((k, v.ok) for k, v in vs))
    metrics["duplex/response_delay_s"] = _mean(
        "duplex/response_delay_s", ((k, v.delay) for k, v in every if v.delay is not None)
    )
    return metrics


def action_turn_taking(episodes: Sequence[EvalEpisode]) -> dict[str, Metric]:
    """Action turn-taking on ``speech_manipulation``, pooled and per suite: the motion starts
    within 1 s after the instruction ends, and not while it is spoken."""
    verdicts = []
    eps = of_task(episodes, "speech_manipulation")
    for e in eps:
        line = line_of(e, "instruction")
        verdicts.append((e.key, line is not None and turn(e, line, _acted).ok))
    out = {"duplex/action_turn_taking": _rate("duplex/action_turn_taking", verdicts)}
    suites = {e.key: _suite(e) for e in eps}
    for suite in sorted(set(suites.values())):
        name = f"duplex/action_turn_taking/{suite}"
        out[name] = _rate(name, ((k, v) for k, v in verdicts if suites[k] == suite))
    return out


def barge_in(episodes: Sequence[EvalEpisode]) -> Metric:
    """Action barge-in success over the ``barge_in`` episodes."""
    return _rate(
        "duplex/barge_in", ((e.key, barge_in_verdict(e).ok) for e in of_task(episodes, "barge_in"))
    )


def rejection(episodes: Sequence[EvalEpisode]) -> dict[str, Metric]:
    """Defective-instruction rejection, all and per defect kind."""
    eps = of_task(episodes, "defective_instruction")
    out = {
        "duplex/rejection": _rate(
            "duplex/rejection", ((e.key, rejection_verdict(e).ok) for e in eps)
        )
    }
    for kind in DEFECT_KINDS:
        mine = [e for e in eps if e.fields.get("defect_kind") == kind]
        if mine:
            name = f"duplex/rejection/{kind}"
            out[name] = _rate(name, ((e.key, rejection_verdict(e).ok) for e in mine))
    return out


def false_refusal(episodes: Sequence[EvalEpisode]) -> Metric:
    """Valid instructions (``speech_manipulation``) answered with a refusal."""
    eps = of_task(episodes, "speech_manipulation")
    return _rate("duplex/false_refusal", ((e.key, refused(e)) for e in eps))


def silence_control(episodes: Sequence[EvalEpisode]) -> Metric:
    """The paper's control condition: no question, so nothing is said (``speech_manipulation``
    episodes with no word said; a crashed one fails)."""
    eps = of_task(episodes, "speech_manipulation")
    return _rate(
        "duplex/silence_control",
        ((e.key, e.error is None and not any(_said(b) for b in e.blocks)) for e in eps),
    )


def context_vqa_accuracy(episodes: Sequence[EvalEpisode], judge: Judge = containment) -> Metric:
    """Context-grounded VQA accuracy over the ``context_vqa`` episodes."""
    eps = of_task(episodes, "context_vqa")
    return _rate("vqa/accuracy", ((e.key, vqa_verdict(e, judge).ok) for e in eps))


def _suite(e: EvalEpisode) -> str:
    return str(e.suite or e.fields.get("suite") or e.env or "all")


def acting_success(
    episodes: Sequence[EvalEpisode], task: str = "speech_manipulation"
) -> dict[str, Metric]:
    """Success rate of ``task``'s episodes, pooled and per suite (tabletop suite, or the env)."""
    prefix = "acting/success" if task == "speech_manipulation" else f"{_short(task)}/success"
    eps = of_task(episodes, task)
    out = {prefix: _rate(prefix, ((e.key, bool(e.success)) for e in eps))}
    for suite in sorted({_suite(e) for e in eps}):
        name = f"{prefix}/{suite}"
        out[name] = _rate(name, ((e.key, bool(e.success)) for e in eps if _suite(e) == suite))
    return out


def _short(task: str) -> str:
    return {"speaking_while_acting": "swa", "context_vqa": "vqa"}.get(task, task)


def chain_protocol(episodes: Sequence[EvalEpisode], length: int = 5) -> dict[str, Metric]:
    """CALVIN's protocol over the ``calvin_chain`` episodes: ``chain/sr_i`` for i = 1..length
    and ``chain/avg_len`` (``sa_moe.eval.chains.chain_rates`` on the same counts)."""
    eps = of_task(episodes, "calvin_chain")
    done = [(e.key, int(e.chain_completed or 0)) for e in eps]
    out = {"chain/avg_len": _mean("chain/avg_len", done)}
    for i in range(1, length + 1):
        out[f"chain/sr_{i}"] = _rate(f"chain/sr_{i}", ((k, d >= i) for k, d in done))
    return out


def speaking_while_acting(
    episodes: Sequence[EvalEpisode], judge: Judge = containment
) -> dict[str, Metric]:
    """Speaking-while-acting: success (pooled, per suite), QA accuracy, both together, and
    turn-taking on the question."""
    eps = of_task(episodes, "speaking_while_acting")
    out = acting_success(eps, "speaking_while_acting")
    qa = {e.key: qa_verdict(e, judge).ok for e in eps}
    out["swa/qa_accuracy"] = _rate("swa/qa_accuracy", qa.items())
    out["swa/joint"] = _rate("swa/joint", ((e.key, bool(e.success) and qa[e.key]) for e in eps))
    turns = []
    for e in eps:
        line = _reply_line(e, ("answer",))
        turns.append((e.key, line is not None and line < len(e.speech) and turn(e, line).ok))
    out["swa/turn_taking"] = _rate("swa/turn_taking", turns)
    return out


def latency(episodes: Sequence[EvalEpisode]) -> dict[str, Metric]:
    """Per-block latency [ms] p50/p90 per stage and in total, real-time factor p50/p90 and the
    share of overrun blocks (real-time factor > 1), over the blocks that ran a model."""
    timed = [e for e in episodes if any(b.realtime_factor is not None for b in e.blocks)]
    out: dict[str, Metric] = {}
    per_stage: dict[str, dict[Key, list[float]]] = {s: {} for s in (*STAGES, "total")}
    rtf: dict[Key, list[float]] = {}
    over: dict[Key, tuple[float, float]] = {}
    for e in timed:
        blocks = [b for b in e.blocks if b.realtime_factor is not None]
        for s in STAGES:
            per_stage[s][e.key] = [float(b.latency_ms.get(s, 0.0)) for b in blocks]
        per_stage["total"][e.key] = [float(sum(b.latency_ms.values())) for b in blocks]
        rtf[e.key] = [float(b.realtime_factor) for b in blocks]
        over[e.key] = (float(sum(r > 1.0 for r in rtf[e.key])), float(len(blocks)))
    for q in (50, 90):
        for s, samples in per_stage.items():
            name = f"cost/latency_{s}_ms_p{q}"
            out[name] = Metric(name, "latency", samples, quantile(q))
        out[f"cost/rtf_p{q}"] = Metric(f"cost/rtf_p{q}", "latency", rtf, quantile(q))
    out["cost/overrun_rate"] = Metric("cost/overrun_rate", "rate", over)
    return out


def crashed(episodes: Sequence[EvalEpisode]) -> Metric:
    """The share of episodes that crashed (each also counts as a failure where it belongs)."""
    return _rate("eval/crashed", ((e.key, e.error is not None) for e in episodes))


# ---------------------------------------------------------------------------------- all of them
@dataclass(frozen=True)
class Family:
    """Metrics computed from some tasks' episodes; ``speech``: they score what the model says
    (n/a for the scripted demonstrator); ``model``: they need a model (n/a for baselines)."""

    tasks: tuple[str, ...]
    compute: Callable[[Sequence[EvalEpisode], Judge], dict[str, Metric]]
    speech: bool = False
    model: bool = False


def _one(fn: Callable[..., Metric]) -> Callable[[Sequence[EvalEpisode], Judge], dict[str, Metric]]:
    def run(eps: Sequence[EvalEpisode], judge: Judge) -> dict[str, Metric]:
        m = fn(eps)
        return {m.name: m}

    return run


def _swa_speech(eps: Sequence[EvalEpisode], judge: Judge) -> dict[str, Metric]:
    out = speaking_while_acting(eps, judge)
    return {k: v for k, v in out.items() if not k.startswith("swa/success")}


def _swa_acting(eps: Sequence[EvalEpisode], judge: Judge) -> dict[str, Metric]:
    return acting_success(eps, "speaking_while_acting")


FAMILIES: tuple[Family, ...] = (
    Family(("asr",), _one(asr_wer), speech=True),
    Family(("spoken_qa",), lambda e, j: {"speech/qa_accuracy": qa_accuracy(e, j)}, speech=True),
    Family(("asr", "spoken_qa"), lambda e, j: turn_taking(e), speech=True),
    Family(("speech_manipulation",), lambda e, j: acting_success(e)),
    Family(("speech_manipulation",), lambda e, j: action_turn_taking(e)),
    Family(("speech_manipulation",), _one(false_refusal), speech=True),
    Family(("speech_manipulation",), _one(silence_control), speech=True),
    Family(("defective_instruction",), lambda e, j: rejection(e), speech=True),
    Family(("barge_in",), _one(barge_in), speech=True),
    Family(
        ("context_vqa",), lambda e, j: {"vqa/accuracy": context_vqa_accuracy(e, j)}, speech=True
    ),
    Family(("speaking_while_acting",), _swa_acting),
    Family(("speaking_while_acting",), _swa_speech, speech=True),
    Family(("calvin_chain",), lambda e, j: chain_protocol(e)),
)
COST = Family((), lambda e, j: latency(e), model=True)


def compute_metrics(
    episodes: Sequence[EvalEpisode],
    tasks: Sequence[str] | None = None,
    *,
    policy: str = "model",
    judge: Judge = containment,
    asr_judge: str | None = None,
) -> dict[str, Metric]:
    """Every metric that ``tasks`` (default: the episodes' tasks) feed, in table order; those the
    policy cannot be scored on are n/a (``Metric.applies`` False). ``asr_judge``: the ASR judge
    the evaluation ran with (the speech-output transcripts are then in the records)."""
    from .speech_out import speech_out_metrics

    tasks = list(dict.fromkeys(tasks if tasks is not None else [e.task for e in episodes]))
    out: dict[str, Metric] = {}
    for fam in FAMILIES:
        if not set(fam.tasks) & set(tasks):
            continue
        applies = not (fam.speech and policy == "scripted")
        for name, m in fam.compute(episodes, judge).items():
            m.applies = applies
            out[name] = m
    for name, m in speech_out_metrics(episodes, judge, asr_judge).items():
        m.applies = policy != "scripted"
        out[name] = m
    if episodes:
        for name, m in COST.compute(episodes, judge).items():
            m.applies = policy == "model"
            out[name] = m
        out["eval/crashed"] = crashed(episodes)
    return out
