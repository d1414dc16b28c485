"""Load-time cutting: a ``RecordedEpisode`` -> the sequence builder's ``EpisodeTimeline``.

The one place where a recorded interaction meets a system's layout, so the 1 s and 0.48 s blocks,
the dense model and the encoder swap all train on the same episodes. Nothing here knows a
modality by name: every segment is read through its bound modality (``Modality.recorded_source``
for inputs, ``target_source`` / ``resample`` / ``target`` for outputs), its ``io``, its budget
and the layout.

The layout is ``system.layout_for(ep.mode)`` (ELLSA's speech-only block for ASR and spoken QA).
With ``B = layout.block_seconds``, ``S = fps * B`` control steps per block and ``T`` recorded
steps:

- blocks: ``ceil(duration / B)``, more if an answer runs past the end (its tail gets blocks of
  silence and zero audio: generation leaves such a tail too);
- audio (``"audio"``): block ``k`` = samples ``[k * B * sr, (k + 1) * B * sr)``, zero-padded;
- a frame source (a camera): block ``k`` reads frame ``floor(k * S)`` clipped to ``T - 1``, the
  observation before the block's actions; the key is the episode's key of the segment's camera
  role (``ep.cameras``), else the modality's own key;
- a series source (``StreamSource.series``): block ``k`` gets what the live loop hands it, the
  readings after each control step of block ``k - 1`` up to the block's frame, i.e. steps
  ``(floor((k - 1) * S), floor(k * S)]`` (block 0: the first reading), concatenated along axis 0;
- inputs are encoded block by block with the modality's streaming ``encode`` after ``reset(1)``,
  exactly as ``DuplexSession`` would (``encode_inputs=False`` / ``training_example``: embedding
  segments hold placeholder counts and the raw blocks come beside them, see
  ``TrainingExample``); a stream the layout needs and the episode lacks is a ``TimelineError``
  (a segment inactive in the mode holds its fill);
- timed answers (``ANSWERS``, the text segment): each answer's ids (``target``) start in block
  ``floor(answer.start / B) + 1``, the first block after the one in which the user's speech
  ended, cut into chunks of the segment's budget, the last ending ``<|silence|>``; silence
  elsewhere (``text_blocks``); overlapping answers are a ``TimelineError``;
- per-step targets (``ACTIONS``, the action segment): block ``k``'s steps are grouped into
  ``budget`` label frames of ``s = S / budget`` steps each (2 for the 20 Hz tabletop at 1 s /
  10 frames, 3 for a 30 Hz table, 1 for a 10 fps port; frame ``g`` covers steps
  ``[floor(g s), floor((g + 1) s))``, at least one), the modality's ``resample`` makes the chunk
  (actions: the mean of the steps' deltas and the last step's gripper, which the runtime
  reproduces by holding each action ``steps_per_action`` steps) and ``target`` its ids. A block
  with no acting step (``ep.acting``; speech-only episodes, holds, after a barge-in) holds the
  segment's fill, the dummy action; a block with some acting steps gets its chunk, its hold steps
  being the no-op rows they were recorded as;
- the system prompt: ``system.prompt_ids[ep.prompt]`` when the layout has one.

``meta`` carries the task, split, seed, mode, prompt, layout, block length and per-block flags
(``user_speaking``: overlaps a speech span; ``speech_end``: holds a speech's end; ``barge_in``:
holds an interrupt's end; ``answer_start`` / ``answering``: an answer's first / any of its
blocks; ``acting``: has an acting step), also set on each ``BlockEvents.flags``.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch

from sa_moe.data.episode import RecordedEpisode
from sa_moe.errors import SaMoeError
from sa_moe.modality.base import ACTIONS, ANSWERS, AUDIO, Frozen, Modality, StreamSource
from sa_moe.sequence.layout import Segment, TimeBlockLayout
from sa_moe.sequence.timeline import BlockEvents, EpisodeTimeline, text_blocks

if TYPE_CHECKING:
    from sa_moe.build import System


class FrozenStore(Protocol):
    """What the loader reads a cache through (``sa_moe.data.cache.TokenCache`` is one)."""

    def episode(
        self, key: int, ep: RecordedEpisode | None = None, system: Any = None
    ) -> dict[str, dict[int, Frozen]]:
        """segment -> item (block, or answer index) -> what the frozen parts made of it."""
        ...


#: float slack for block arithmetic (0.96 s / 0.48 s must be block 2, not 1.9999999)
EPS = 1e-9
FLAGS = ("user_speaking", "speech_end", "barge_in", "answer_start", "answering", "acting")


class TimelineError(SaMoeError, ValueError):
    """An episode that cannot be cut for a system's layout (names the episode, segment, key)."""


# ---------------------------------------------------------------------------- block arithmetic
def num_blocks(duration: float, block_seconds: float) -> int:
    """Blocks covering ``duration`` seconds: ``ceil(duration / block_seconds)`` (at least 1)."""
    return max(1, math.ceil(duration / block_seconds - EPS))


def block_of(t: float, block_seconds: float) -> int:
    """The block holding time ``t``: ``floor(t / block_seconds)``."""
    return math.floor(t / block_seconds + EPS)


def block_step(block: int, steps_per_block: float) -> int:
    """First control step of ``block`` (unclipped): ``floor(block * steps_per_block)``."""
    return math.floor(block * steps_per_block + EPS)


def step_groups(block: int, budget: int, steps_per_block: float) -> list[tuple[int, int]]:
    """The control steps ``[start, stop)`` (unclipped) of each of ``block``'s ``budget`` frames.

    Frame ``g = block * budget + j`` covers ``[floor(g s), floor((g + 1) s))`` with
    ``s = steps_per_block / budget``, and at least its first step (``s < 1`` repeats a step).
    """
    s = steps_per_block / budget
    out = []
    for g in range(block * budget, (block + 1) * budget):
        a, b = math.floor(g * s + EPS), math.floor((g + 1) * s + EPS)
        out.append((a, max(b, a + 1)))
    return out


# ---------------------------------------------------------------------------- the plan
@dataclass
class AnswerSlot:
    """One answer for a timed-answers segment: its index in ``ep.answers``, text, first block."""

    index: int
    text: str
    start_block: int
    kind: str


@dataclass
class EpisodePlan:
    """What an episode needs of a system's layout, before any tokenizer or encoder runs.

    inputs: (segment, modality, source) of every live input stream (source resolved against the
    episode's camera roles); answers: (segment, modality, slots) of every timed-answers output;
    series: (segment, modality, source, {block: raw chunk [budget, D]}) of every per-step output,
    chunks only for blocks with an acting step; unfed: active input segments without a modality.
    """

    episode: RecordedEpisode
    layout: TimeBlockLayout
    where: str
    base_blocks: int
    inputs: list[tuple[Segment, Modality, StreamSource]] = field(default_factory=list)
    answers: list[tuple[Segment, Modality, list[AnswerSlot]]] = field(default_factory=list)
    series: list[tuple[Segment, Modality, StreamSource, dict[int, np.ndarray]]] = field(
        default_factory=list
    )
    unfed: list[str] = field(default_factory=list)
    acting_blocks: list[int] = field(default_factory=list)

    @property
    def block_seconds(self) -> float:
        """B."""
        return float(self.layout.block_seconds)

    @property
    def steps_per_block(self) -> float:
        """Control steps per block, ``fps * B`` (0 without recorded steps)."""
        return float(self.episode.fps) * self.block_seconds

    def num_blocks(self, answer_ids: Mapping[str, Sequence[Sequence[Any]]]) -> int:
        """Blocks of the timeline: the episode's, or more for an answer running past its end.

        answer_ids: segment -> the ids of each of its slots. Overlapping answers raise.
        """
        n = self.base_blocks
        for seg, _, slots in self.answers:
            budget = _budget(seg, self.where)
            spans = []
            for slot, ids in zip(slots, answer_ids[seg.name], strict=True):
                end = slot.start_block + -(-(len(ids) + 1) // budget)  # ids + <|silence|>
                spans.append((slot.start_block, end, slot))
            spans.sort(key=lambda x: x[0])
            for (_, end1, a), (start2, _, b) in zip(spans, spans[1:]):
                if start2 < end1:
                    raise TimelineError(
                        f"{self.where}: answers {a.index} ({a.kind} {a.text[:40]!r}, blocks "
                        f"{a.start_block}..{end1 - 1}) and {b.index} ({b.kind} {b.text[:40]!r}, "
                        f"from block {start2}) overlap in {seg.name!r} at {self.block_seconds} s "
                        f"per block ({budget} ids each); space the speech they answer further "
                        "apart or shorten the first answer"
                    )
            n = max([n, *(end for _, end, _ in spans)])
        return n

    def input_blocks(self, segment: Segment, source: StreamSource, n: int) -> list[Any]:
        """The raw stream of one input segment, one entry per block (no batch dimension)."""
        ep = self.episode
        if source.key == AUDIO:
            per = round(self.block_seconds * ep.sample_rate)
            audio = np.zeros(n * per, dtype=np.float32)
            a = np.asarray(ep.audio, dtype=np.float32)[: n * per]
            audio[: len(a)] = a
            return [audio[k * per : (k + 1) * per] for k in range(n)]
        arr = ep.frames.get(source.key)
        if arr is None:
            arr = ep.observations.get(source.key)
        if arr is None:
            raise self._missing(segment, source.key)
        T = len(arr)
        if T == 0 or ep.fps <= 0:
            raise TimelineError(
                f"{self.where}: segment {segment.name!r} reads {source.key!r}, which has {T} "
                f"steps at fps={ep.fps}; record the stream with its control rate"
            )
        spb = self.steps_per_block
        frame = [min(block_step(k, spb), T - 1) for k in range(n)]
        if not source.series:
            return [arr[i] for i in frame]
        out = []
        for k in range(n):  # empty past the end of the recording
            lo = 0 if k == 0 else frame[k - 1] + 1
            out.append(arr[lo : frame[k] + 1].reshape(-1, *arr.shape[2:]))
        return out

    def _missing(self, segment: Segment, key: str) -> TimelineError:
        ep = self.episode
        return TimelineError(
            f"{self.where}: segment {segment.name!r} of layout {self.layout.name!r} reads "
            f"{key!r}, which the episode does not have (frames: {sorted(ep.frames)}, "
            f"observations: {sorted(ep.observations)}, cameras: {dict(ep.cameras)}); record "
            "that stream, map its camera role in `cameras`, or use a layout without the segment"
        )


def _budget(seg: Segment, where: str) -> int:
    if seg.budget is None or seg.budget < 1:
        raise TimelineError(
            f"{where}: segment {seg.name!r} has budget {seg.budget}; cutting its targets into "
            "blocks needs a budget of at least 1 per block"
        )
    return int(seg.budget)


def describe(ep: RecordedEpisode) -> str:
    """How errors name an episode: ``episode <task>/<split>/seed <seed>``."""
    return f"episode {ep.task}/{ep.split}/seed {ep.seed}"


def plan_episode(ep: RecordedEpisode, system: System, cached: Collection[str] = ()) -> EpisodePlan:
    """Resolve every segment of ``system.layout_for(ep.mode)`` against ``ep`` (no encoding).

    cached: segments a token cache supplies: their raw streams need not be in ``ep`` (a reader of
    the cache decodes no video)."""
    where = describe(ep)
    try:
        layout = system.layout_for(ep.mode)
    except SaMoeError as exc:
        raise TimelineError(f"{where}: {exc}") from exc
    bs = float(layout.block_seconds)
    plan = EpisodePlan(ep, layout, where, num_blocks(ep.duration, bs))
    for seg in layout.segments:
        if not layout.is_active(seg):
            continue  # holds its fill in this mode
        mod = system.modality(seg)
        if seg.is_output:
            src = mod.target_source(seg) if mod is not None else None
            if src is None:
                continue
            if src.key == ANSWERS and not src.series:
                slots = [
                    AnswerSlot(i, a.text, block_of(a.start, bs) + 1, a.kind)
                    for i, a in enumerate(ep.answers)
                ]
                plan.answers.append((seg, mod, slots))
            elif src.series:
                plan.series.append((seg, mod, src, _chunks(plan, seg, mod, src)))
            else:
                raise TimelineError(
                    f"{where}: output segment {seg.name!r}: modality {mod.spec.name!r} records "
                    f"its targets as {src}; the loader reads {ANSWERS!r} (timed answers) or a "
                    "per-step series (StreamSource(key, series=True))"
                )
            continue
        if mod is None:
            plan.unfed.append(seg.name)
            continue
        src = mod.recorded_source(seg, ep.cameras)
        if src is None:
            continue
        missing = src.key != AUDIO and src.key not in ep.frames and src.key not in ep.observations
        if missing and seg.name not in cached:
            raise plan._missing(seg, src.key)  # before anything is encoded
        plan.inputs.append((seg, mod, src))
    plan.acting_blocks = _acting_blocks(plan)
    return plan


def _acting(ep: RecordedEpisode) -> np.ndarray:
    """bool [T]: the steps whose actions are the demonstrator's."""
    if ep.actions is None:
        return np.zeros(0, dtype=bool)
    if ep.acting is None:
        return np.ones(len(ep.actions), dtype=bool)
    return np.asarray(ep.acting, dtype=bool)


def _acting_blocks(plan: EpisodePlan) -> list[int]:
    acting = _acting(plan.episode)
    spb = plan.steps_per_block
    if not len(acting) or spb <= 0:
        return []
    out = []
    for k in range(plan.base_blocks):
        a, b = block_step(k, spb), max(block_step(k + 1, spb), block_step(k, spb) + 1)
        if acting[a:b].any():
            out.append(k)
    return out


def _chunks(
    plan: EpisodePlan, seg: Segment, mod: Modality, src: StreamSource
) -> dict[int, np.ndarray]:
    """block -> the raw chunk ``[budget, D]`` of a per-step target, for blocks with readings
    (``ACTIONS``: with an acting step)."""
    ep = plan.episode
    if src.key == ACTIONS:
        if ep.actions is None:
            return {}  # nothing recorded: every block holds the dummy action
        steps, acting = np.asarray(ep.actions), _acting(ep)
    else:
        if src.key not in ep.observations:
            raise plan._missing(seg, src.key)
        steps = np.asarray(ep.observations[src.key])
        acting = np.ones(len(steps), dtype=bool)
    if not len(steps):
        return {}
    if ep.fps <= 0:
        raise TimelineError(
            f"{plan.where}: segment {seg.name!r} learns from {src.key!r} per control step, but "
            f"fps={ep.fps}; record the control rate"
        )
    budget, spb, T = _budget(seg, plan.where), plan.steps_per_block, len(steps)
    out: dict[int, np.ndarray] = {}
    for k in range(plan.base_blocks):
        groups = step_groups(k, budget, spb)
        lo, hi = groups[0][0], groups[-1][1]
        if lo >= T or not acting[lo:hi].any():
            continue
        chunk = mod.resample(seg, [steps[min(a, T) : min(b, T)] for a, b in groups])
        out[k] = np.asarray(chunk)
    return out


# ---------------------------------------------------------------------------- the timeline
@dataclass
class SegmentInputs:
    """The raw inputs of one embedding segment, block by block, for the trainer to encode.

    blocks: per block, the raw stream (``[samples]`` of audio, a series ``[readings, ...]``)
    when ``frozen`` is False (encode with ``modality.encode(segment, raw[None], block=k)[0]``),
    or what the modality's frozen parts made of it (``Modality.frozen``: ``{"fbank": ...,
    "encoder": ...}``) when True (``modality.from_frozen(segment, parts, block=k)``); either way
    after ``modality.reset(1)``, in block order. ``TrainingExample.encode`` does it.
    """

    segment: str
    blocks: list[Any]
    frozen: bool


@dataclass
class TrainingExample:
    """An episode cut for training with a trainable encoder part (the speech adapter).

    timeline: the timeline with a placeholder count (``segment.budget``) in every block of each
    embedding input segment (ids everywhere else, labels included), ready for
    ``SequenceBuilder.build`` (``SequenceBatch.embed_sources`` say where each run goes);
    inputs: segment -> ``SegmentInputs``; meta: as ``timeline.meta``.
    """

    timeline: EpisodeTimeline
    inputs: dict[str, SegmentInputs]
    meta: dict[str, Any]

    def encode(self, system: System) -> EpisodeTimeline:
        """The timeline with every placeholder replaced by its embeddings ``[n, hidden]``,
        computed now with autograd as the caller sets it (gradients reach the adapter). Each
        modality's live streaming state is left as it was."""
        layout = system.layout_for(self.meta["mode"])
        per_segment: dict[str, list[Any]] = {}
        for name, inp in self.inputs.items():
            seg = layout.segment(name)
            mod = system.modality(seg)
            with _own_stream(mod):
                if inp.frozen:
                    out = [mod.from_frozen(seg, p, block=k) for k, p in enumerate(inp.blocks)]
                else:
                    out = [
                        mod.encode(seg, _batch(raw), block=k)[0] for k, raw in enumerate(inp.blocks)
                    ]
            per_segment[name] = out
        blocks = [
            BlockEvents(
                {
                    **ev.content,
                    **{n: v[k] for n, v in per_segment.items() if k < len(v)},
                },
                flags=ev.flags,
            )
            for k, ev in enumerate(self.timeline.blocks)
        ]
        return EpisodeTimeline(blocks, self.timeline.prompt_ids, dict(self.timeline.meta))


class _own_stream:
    """``reset(1)`` on entry, the previous streaming state restored on exit."""

    def __init__(self, mod: Modality) -> None:
        self.mod = mod

    def __enter__(self) -> Modality:
        self.saved = self.mod.get_streaming_state()
        self.mod.reset(1)
        return self.mod

    def __exit__(self, *exc: Any) -> None:
        self.mod.set_streaming_state(self.saved)


def _batch(raw: Any) -> Any:
    """One item -> a batch of one (``[1, ...]``)."""
    if isinstance(raw, torch.Tensor):
        return raw[None]
    return np.asarray(raw)[None]


def episode_timeline(
    ep: RecordedEpisode,
    system: System,
    *,
    cache: FrozenStore | None = None,
    key: int | None = None,
    encode_inputs: bool = True,
) -> EpisodeTimeline:
    """Cut ``ep`` into the timeline of ``system.layout_for(ep.mode)`` (see the module docstring).

    cache, key: a ``TokenCache`` opened for ``system`` and the episode's key in it: the frozen
    parts' outputs are read from there instead of running the tokenizers (same result).
    encode_inputs: False = placeholder counts in embedding input segments
    (``training_example(...).timeline``). Streaming modalities are left as they were.
    """
    return _cut(ep, system, cache, key, encode_inputs).timeline


def training_example(
    ep: RecordedEpisode,
    system: System,
    *,
    cache: FrozenStore | None = None,
    key: int | None = None,
) -> TrainingExample:
    """``ep`` cut for training: placeholders in embedding input segments and their raw (or
    cached frozen) inputs beside them, for ``TrainingExample.encode`` with gradients."""
    return _cut(ep, system, cache, key, encode_inputs=False)


def _cut(
    ep: RecordedEpisode,
    system: System,
    cache: FrozenStore | None,
    key: int | None,
    encode_inputs: bool,
) -> TrainingExample:
    cached: dict[str, dict[int, Frozen]] = {}
    if cache is not None:
        if key is None:
            raise TimelineError(
                f"{describe(ep)}: a cache was given without the episode's key; pass key= (the "
                "index the cache was built with)"
            )
        cached = cache.episode(key, ep, system)
    plan = plan_episode(ep, system, cached=set(cached))
    layout, where = plan.layout, plan.where
    prompt_ids = None
    if layout.prompt is not None:
        if ep.prompt not in system.prompt_ids:
            raise TimelineError(
                f"{where}: no system prompt {ep.prompt!r} (available: "
                f"{sorted(system.prompt_ids)}); set the episode's prompt to one of them or add "
                "it to the text modality's prompts"
            )
        prompt_ids = list(system.prompt_ids[ep.prompt])

    # timed answers first: their length may add blocks
    answer_ids: dict[str, list[list[Any]]] = {}
    for seg, mod, slots in plan.answers:
        have = cached.get(seg.name)
        answer_ids[seg.name] = [
            list(mod.from_frozen(seg, have[s.index], block=s.start_block))  # type: ignore[arg-type]
            if have is not None
            else list(mod.target(seg, s.text))
            for s in slots
        ]
    n = plan.num_blocks(answer_ids)

    content: dict[str, list[Any]] = {}
    inputs: dict[str, SegmentInputs] = {}
    for seg, mod, src in plan.inputs:
        have = cached.get(seg.name)
        if not encode_inputs and seg.content == "embeddings":
            count = _budget(seg, where)
            content[seg.name] = [count] * n
            if have is not None:
                inputs[seg.name] = SegmentInputs(seg.name, [have[k] for k in range(n)], True)
            else:
                inputs[seg.name] = SegmentInputs(seg.name, plan.input_blocks(seg, src, n), False)
            continue
        with torch.no_grad(), _own_stream(mod):
            if have is not None:
                out = [mod.from_frozen(seg, have[k], block=k) for k in range(n)]
            else:
                raws = plan.input_blocks(seg, src, n)
                out = [mod.encode(seg, _batch(r), block=k)[0] for k, r in enumerate(raws)]
        content[seg.name] = [o.detach() if isinstance(o, torch.Tensor) else o for o in out]

    owner: dict[int, int] = {}
    starts: set[int] = set()
    for seg, _, slots in plan.answers:
        placed = [(ids, s.start_block) for ids, s in zip(answer_ids[seg.name], slots, strict=True)]
        budget = _budget(seg, where)
        content[seg.name] = list(text_blocks(placed, n, budget))
        for ids, start in placed:
            starts.add(start)
            for b in range(start, start + -(-(len(ids) + 1) // budget)):
                owner[b] = start
    for seg, mod, _, chunks in plan.series:
        have = cached.get(seg.name)
        labels: list[Any] = [None] * n
        for k, chunk in chunks.items():
            if have is not None:
                labels[k] = list(mod.from_frozen(seg, have[k], block=k))  # type: ignore[arg-type]
            else:
                labels[k] = list(mod.target(seg, chunk))
        content[seg.name] = labels

    flags = _flags(plan, n, owner, starts)
    blocks = []
    for k in range(n):
        c = {name: v[k] for name, v in content.items() if v[k] is not None}
        blocks.append(BlockEvents(c, flags=frozenset(f for f, ks in flags.items() if k in ks)))
    meta = {
        "task": ep.task,
        "split": ep.split,
        "seed": int(ep.seed),
        "mode": ep.mode,
        "prompt": ep.prompt,
        "env": ep.env,
        "env_task": ep.env_task,
        "instruction": ep.instruction,
        "layout": layout.name,
        "block_seconds": plan.block_seconds,
        "num_blocks": n,
        "episode_blocks": plan.base_blocks,
        "key": key,
        "fields": dict(ep.fields),
        "answers": [
            {"segment": seg.name, "index": s.index, "kind": s.kind, "start_block": s.start_block}
            for seg, _, slots in plan.answers
            for s in slots
        ],
        "flags": {f: sorted(ks) for f, ks in flags.items()},
        "unfed": list(plan.unfed),
    }
    timeline = EpisodeTimeline(blocks, prompt_ids=prompt_ids, meta=meta)
    return TrainingExample(timeline, inputs, meta)


def _flags(plan: EpisodePlan, n: int, owner: Mapping[int, int], starts: set[int]) -> dict:
    bs, ep = plan.block_seconds, plan.episode
    flags: dict[str, set[int]] = {f: set() for f in FLAGS}
    for s in ep.speech:
        for k in range(n):
            if s.start < (k + 1) * bs and s.end > k * bs:
                flags["user_speaking"].add(k)
        end = min(block_of(s.end, bs), n - 1)
        flags["speech_end"].add(end)
        if s.kind == "interrupt":
            flags["barge_in"].add(end)
    flags["answer_start"] = {b for b in starts if b < n}
    flags["answering"] = set(owner)
    flags["acting"] = set(plan.acting_blocks)
    return flags


__all__ = [
    "EpisodePlan",
    "FrozenStore",
    "SegmentInputs",
    "TimelineError",
    "TrainingExample",
    "block_of",
    "block_step",
    "episode_timeline",
    "num_blocks",
    "plan_episode",
    "step_groups",
    "training_example",
]
