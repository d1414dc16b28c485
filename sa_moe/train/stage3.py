"""Stage 3: train the speech output (connector + unit LM + unit-to-mel decoder), the rest frozen.

Per episode (``speech_example``): the episode is cut for the system's layout
(``sa_moe.data.timeline.training_example``), its inputs encoded and the whole SA-MoE run once
without gradients over the training timeline (``system.sequence_builder``); the speech expert's
last-layer states at each answering block's text positions (the rows after ``<bot>`` that hold
the chunk's ids, not ``<silence>`` / ``<eot>``) are that block's conditioning, exactly what
``DuplexSession`` hands the speech output when it says the same chunk. The targets are the
answer's units per block (``AnswerTargets``): the answer spoken by espeak-ng with the model's voice,
cut at the chunk ends by word timings (``speech_out.render.chunk_spans``: a word belongs to the
chunk that holds its last character) and quantised by the unit codebook; the decoder learns the
render's log-mel from its units.

The loss of a batch is ``unit cross-entropy (token mean over units and <eoc>) + mel_weight *
log-mel L1 (frame mean)``, both means over the whole optimiser batch whatever the micro-batching.

``Stage3Trainer`` is what ``sa-moe train train=stage3|small_stage3`` runs. It is the ``Trainer``
  (checked recipe, the parameter table, datasets and their token caches, mixture-weighted seeded
  batches, AdamW with the closed-form schedule, ``metrics.jsonl``, validation, atomic keep-last-K
  checkpoints of the speech output only, exact resume) with the stage-3 example and loss: each
  episode's ``SpeechExample`` is computed once (the experts are frozen, so it never changes) and
  episodes without a spoken answer are dropped before the batch order is made.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch

from sa_moe.errors import SaMoeError
from sa_moe.train.data import kept_rng, micro_batches, training_builder
from sa_moe.train.loop import Trainer, TrainError
from sa_moe.train.recipe import TrainConfigError

if TYPE_CHECKING:
    from sa_moe.build import System
    from sa_moe.data.episode import RecordedEpisode
    from sa_moe.plugins.speech_out.embedded import Chunk


class Stage3Error(SaMoeError, ValueError):
    """A system or episode stage 3 cannot train on (names it and the way out)."""


@dataclass
class AnswerTarget:
    """One answer spoken: its units ``[U]`` (LongTensor), log-mel ``[4 U, n_mels]`` and the
    render's word timings (``render.Render``)."""

    units: torch.Tensor
    logmel: torch.Tensor
    render: Any


class AnswerTargets:
    """Answer text -> ``AnswerTarget`` (espeak render + units), computed once per text."""

    def __init__(self, codebook: Any) -> None:
        self.codebook = codebook
        self._memo: dict[str, AnswerTarget] = {}

    def __call__(self, text: str) -> AnswerTarget:
        if text not in self._memo:
            from sa_moe.plugins.speech_out.render import render
            from sa_moe.plugins.speech_out.units import padded

            r = render(text)
            wave = padded(r.wave, self.codebook.mel_config.samples_per_unit)
            lm = self.codebook.mel.logmel(wave)
            self._memo[text] = AnswerTarget(self.codebook.encode(wave), lm, r)
        return self._memo[text]


@dataclass
class SpeechExample:
    """One episode's stage-3 data: ``chunks`` (per answering block, in block order: hidden
    ``[N, d]``, text ids ``[N]``, target units) and ``mels`` (per answer: its units and log-mel)."""

    chunks: list[Chunk] = field(default_factory=list)
    mels: list[tuple[list[int], torch.Tensor]] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)


def _char_ends(tokenizer: Any, text: str, ids: Sequence[int], cuts: Sequence[int]) -> list[int]:
    """Character offsets in ``text`` where each chunk of ``ids`` ends (``cuts``: id counts)."""
    full = tokenizer.decode(list(ids))
    out = []
    for c in cuts:
        prefix = tokenizer.decode(list(ids[:c]))
        if full == text:
            out.append(len(prefix))
        else:  # the tokenizer normalises: place the cut proportionally
            out.append(round(len(text) * len(prefix) / max(len(full), 1)))
    return out


def answer_chunk_units(
    target: AnswerTarget,
    tokenizer: Any,
    text: str,
    chunks: Sequence[Sequence[int]],
    samples_per_unit: int = 640,
) -> list[list[int]]:
    """The answer's units cut per text chunk (``chunks``: the ids each block says, in order;
    ``render.chunk_spans``: a word goes with the chunk holding its last character); every unit
    once, in order, the last chunk to the end of the render."""
    from sa_moe.plugins.speech_out.render import chunk_spans

    ids_all = [i for c in chunks for i in c]
    cuts = [sum(len(c) for c in chunks[: j + 1]) for j in range(len(chunks))]
    ends = _char_ends(tokenizer, text, ids_all, cuts)
    ends[-1] = max(ends[-1], len(text))
    units = target.units.tolist()
    out = []
    for j, (s0, s1) in enumerate(chunk_spans(target.render, ends)):
        u0 = min(round(s0 / samples_per_unit), len(units))
        u1 = len(units) if j == len(chunks) - 1 else min(round(s1 / samples_per_unit), len(units))
        out.append(units[u0:u1])
    return out


@torch.no_grad()
def speech_example(
    system: System,
    episode: RecordedEpisode,
    targets: AnswerTargets,
    cache: Any = None,
    key: int | None = None,
    history: str = "mask",
) -> SpeechExample:
    """The stage-3 data of ``episode`` (see the module docstring); episodes with no answer give
    an example with no chunks."""
    from sa_moe.data.timeline import training_example
    from sa_moe.plugins.speech_out.embedded import Chunk

    ex = training_example(episode, system, cache=cache, key=key)
    mode = ex.meta["mode"]
    layout = system.layout_for(mode)
    timeline = ex.encode(system)
    device = next(system.model.parameters()).device
    batch = training_builder(system, mode, history).build([timeline]).to(device)
    was = system.model.training
    system.model.eval()
    try:
        out = system.model(**batch.model_inputs(), return_logits=False)
    finally:
        system.model.train(was)
    result = SpeechExample(meta=dict(ex.meta))
    spu = targets.codebook.mel_config.samples_per_unit
    for slot in ex.meta["answers"]:
        seg = layout.segment(slot["segment"])
        mod = system.modality(seg)
        tokenizer = getattr(mod, "tokenizer", None)
        if tokenizer is None:
            raise Stage3Error(
                f"segment {seg.name!r}: modality {type(mod).__name__} has no tokenizer to map its "
                "ids back to the answer's words; stage 3 needs a text modality with one"
            )
        e = layout.expert_index(seg.expert)
        index, hidden = out.index[e], out.hidden_states[e]
        text = episode.answers[slot["index"]].text
        tgt = targets(text)
        blocks, ids_all = [], []
        k = slot["start_block"]
        while k < len(timeline.blocks):
            content = list(timeline.blocks[k].content.get(seg.name, ()))
            ids = [int(i) for i in content if not isinstance(i, str)]
            if not ids:
                break
            blocks.append((k, ids))
            ids_all += ids
            if len(ids) < len(content):  # the chunk with <silence>: the answer's last
                break
            k += 1
        if not blocks:
            continue
        per_chunk = answer_chunk_units(tgt, tokenizer, text, [ids for _, ids in blocks], spu)
        for (blk, ids), units in zip(blocks, per_chunk, strict=True):
            start, _ = batch.spans[(0, blk, seg.name)]  # <bot> at start, the ids after it
            rows = torch.arange(start + 1, start + 1 + len(ids), device=index.device)
            pos = torch.searchsorted(index, rows)
            if not bool((index[pos.clamp(max=len(index) - 1)] == rows).all()):
                raise Stage3Error(
                    f"block {blk}: the text rows of {seg.name!r} are not routed to expert "
                    f"{seg.expert!r}; the layout must route the text segment to one expert"
                )
            result.chunks.append(Chunk(hidden[pos].detach().float().cpu(), ids, units))
        result.mels.append((tgt.units.tolist(), tgt.logmel))
    return result


def stage3_sums(
    speech_output: Any, examples: Sequence[SpeechExample], per_example: list | None = None
) -> tuple[torch.Tensor, int, torch.Tensor, int]:
    """(unit CE summed, its targets, mel L1 summed over frames, frames) of ``examples``;
    ``per_example`` (a list) gets each answering example's (unit CE sum, targets)."""
    streams = [ex.chunks for ex in examples if ex.chunks]
    if not streams:
        raise Stage3Error(
            "stage 3 got a batch with no answering block; train on tasks whose episodes answer "
            "(spoken_qa, speaking_while_acting, ...)"
        )
    if callable(getattr(speech_output, "unit_losses", None)):
        per, counts = speech_output.unit_losses(streams)
        if per_example is not None:
            per_example += [(float(v), c) for v, c in zip(per.detach(), counts, strict=True)]
        ce, n = per.sum(), int(sum(counts))
    else:  # a speech output with only the batch sum: no per-example split
        ce, n = speech_output.unit_loss(streams)
    l1, frames = speech_output.mel_loss([m for ex in examples for m in ex.mels])
    return ce, n, l1, frames


def example_counts(example: SpeechExample, frames_per_unit: int = 4) -> tuple[int, int]:
    """The (unit targets, mel frames) ``example`` adds to the loss's denominators: each chunk's
    units plus its ``<eoc>``, and ``frames_per_unit`` frames per unit of each answer."""
    units = sum(len(c.units or ()) + 1 for c in example.chunks)
    frames = sum(frames_per_unit * len(u) for u, _ in example.mels)
    return units, frames


def stage3_loss(
    speech_output: Any, examples: Sequence[SpeechExample], mel_weight: float = 1.0
) -> tuple[torch.Tensor, dict[str, float]]:
    """The batch loss ``unit CE + mel_weight * mel L1`` and its parts (``unit_loss``, ``mel_loss``,
    ``units``, ``frames``)."""
    ce, n, l1, frames = stage3_sums(speech_output, examples)
    unit = ce / max(n, 1)
    mel = l1 / max(frames, 1)
    loss = unit + mel_weight * mel
    return loss, {
        "unit_loss": float(unit.detach()),
        "mel_loss": float(mel.detach()),
        "units": n,
        "frames": frames,
    }


def _check_speech_output(system: System) -> Any:
    so = system.speech_output
    if so is None or not all(hasattr(so, a) for a in ("unit_loss", "mel_loss", "parameters")):
        raise Stage3Error(
            f"stage 3 trains the system's speech output, but it is {type(so).__name__}; build an "
            "experiment with a trainable one: speech_output=embedded"
        )
    return so


class Stage3Sums:
    """A stage-3 step's summed unit cross-entropy and mel L1 with their counts (the
    ``LossSums`` interface ``Trainer._finish_step`` logs: ``metrics`` and ``rows``)."""

    def __init__(self, mel_weight: float) -> None:
        self.mel_weight = mel_weight
        self.ce = 0.0
        self.units = 0
        self.l1 = 0.0
        self.frames = 0
        self.tasks: dict[str, list[float]] = {}

    def add(self, ce: float, units: int, l1: float, frames: int) -> None:
        """Add a micro-batch's sums."""
        self.ce += ce
        self.units += units
        self.l1 += l1
        self.frames += frames

    def add_task(self, task: str, ce: float, units: int) -> None:
        """Add one episode's unit cross-entropy sum to its task's."""
        t = self.tasks.setdefault(task, [0.0, 0])
        t[0] += ce
        t[1] += units

    @property
    def rows(self) -> int:
        """Units predicted (logged as ``tokens``)."""
        return self.units

    def metrics(self, prefix: str = "") -> dict[str, float]:
        """``loss`` (unit CE + mel_weight * mel L1), ``unit_loss``, ``mel_loss``, and the unit
        loss per task (``unit_loss/<task>``)."""
        unit = self.ce / max(self.units, 1)
        mel = self.l1 / max(self.frames, 1)
        out = {
            f"{prefix}loss": unit + self.mel_weight * mel,
            f"{prefix}unit_loss": unit,
            f"{prefix}mel_loss": mel,
        }
        for task, (s, n) in self.tasks.items():
            if n:
                out[f"{prefix}unit_loss/{task}"] = s / n
        return out


class Stage3Trainer(Trainer):
    """``sa-moe train train=stage3``: the speech output trains, everything else frozen (see the
    module docstring). Needs an experiment with a trainable ``speech_output`` (``embedded``);
    ``train.init`` is normally the stage-2 run whose experts condition it."""

    build_parts = (*Trainer.build_parts, "voice")
    trains_speech_output = True

    def __init__(self, cfg: Any, out: Any, console: Any = None, **kwargs: Any) -> None:
        super().__init__(cfg, out, console, **kwargs)
        if cfg.get("speech_output") is None:  # before anything is built
            raise TrainConfigError(
                "train.stage=3 trains the speech output, and this experiment has none; add "
                "speech_output=embedded (the trainable default)"
            )

    def _filter_data(self) -> None:
        self.speech_output = _check_speech_output(self.system)
        self.targets = AnswerTargets(self.speech_output.codebook)
        self.frames_per_unit = int(self.speech_output.codebook.mel_config.frames_per_unit)
        self._speech: dict[tuple[int, int, int], SpeechExample] = {}
        for which, data in (("train", self.data), ("validation", self.val)):
            if data is None:
                continue
            keep = [i for i in range(len(data)) if self.example_of(data, i).chunks]
            if len(keep) < len(data):
                self.notice(
                    f"{len(data) - len(keep)} of the {len(data)} {which} episodes speak no answer; "
                    "stage 3 leaves them out"
                )
            if not keep:
                raise Stage3Error(
                    f"none of the {len(data)} {which} episodes speaks an answer; stage 3 trains on "
                    "tasks whose episodes answer: train.tasks={spoken_qa: 1.0, "
                    "speaking_while_acting: 1.0, ...}"
                )
            data.select(keep)

    def example_of(self, data: Any, i: int) -> SpeechExample:
        """The ``SpeechExample`` of ``data.refs[i]`` (computed once per episode)."""
        ref = data.refs[i]
        key = (id(data), ref.dataset, ref.index)
        if key not in self._speech:
            cache = data.caches[ref.dataset]
            episode = data.datasets[ref.dataset].episode(ref.index)
            with kept_rng():  # never moves the training RNG (exact resume)
                self._speech[key] = speech_example(
                    self.system,
                    episode,
                    self.targets,
                    cache=cache,
                    key=ref.index if cache is not None else None,
                    history=self.recipe.history,
                )
        return self._speech[key]

    def _loss_sums(self, data: Any, batch: Sequence[int], backward: bool) -> Stage3Sums:
        r = self.recipe
        exs = {i: self.example_of(data, i) for i in batch}
        counts = [example_counts(exs[i], self.frames_per_unit) for i in batch]
        n_all = max(sum(c[0] for c in counts), 1)
        f_all = max(sum(c[1] for c in counts), 1)
        sums = Stage3Sums(r.mel_weight)
        for items in micro_batches(data.refs, batch, r.micro_batch_size):
            each: list[tuple[float, int]] = []
            ce, n, l1, frames = stage3_sums(self.speech_output, [exs[i] for i in items], each)
            want = [example_counts(exs[i], self.frames_per_unit) for i in items]
            if (n, frames) != (sum(w[0] for w in want), sum(w[1] for w in want)):
                raise TrainError(
                    f"stage 3: a micro-batch has {n} unit targets and {frames} mel frames, its "
                    f"examples count {want}; the speech output's losses changed their counting"
                )
            if backward:
                (ce / n_all + r.mel_weight * l1 / f_all).backward()
            sums.add(float(ce.detach()), n, float(l1.detach()), frames)
            if each:  # every item answers (the others were left out)
                for i, (s_i, n_i) in zip(items, each, strict=True):
                    sums.add_task(data.refs[i].task, s_i, n_i)
        return sums

    def train_step(self, step: int) -> dict[str, Any]:
        """Optimiser step ``step`` (1-based) of the speech output; returns its metrics."""
        t0 = time.perf_counter()
        lr = self.recipe.schedule.lr_at(step)
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        self._set_mode(True)
        sums = self._loss_sums(self.data, self.sampler.batch(step - 1), backward=True)
        return self._finish_step(step, lr, t0, sums)

    def validate(self) -> dict[str, float]:
        """``val/loss``, ``val/unit_loss``, ``val/mel_loss`` over the validation episodes."""
        if self.val is None:
            return {}
        self._set_mode(False)
        with torch.no_grad():
            sums = self._loss_sums(self.val, range(len(self.val)), backward=False)
        self._set_mode(True)
        return sums.metrics("val/")


__all__ = [
    "AnswerTarget",
    "AnswerTargets",
    "SpeechExample",
    "Stage3Error",
    "answer_chunk_units",
    "Stage3Sums",
    "Stage3Trainer",
    "example_counts",
    "speech_example",
    "stage3_sums",
    "stage3_loss",
]
