"""DuplexSession: one time block in, what the model says and does out.

Per block (incremental backend): encode the audio chunk with the stateful speech front end,
tokenize the camera frames, append the block's input rows (``<bos> speech <eos> <boi> front <eoi>
<boi> wrist <eoi> <bot>``) to the unified KV cache, decode text until ``<eot>`` (``<silence>``
ends an answer), force ``<boa>``, decode FAST ids until ``<eoa>``, decode them to actions, and
evict rows outside the layout's history windows. The re-prefill backend rebuilds the whole
context every block, re-encoding the whole utterance (the authors' way); it is the latency
baseline and the reference the incremental backend is checked against.

The behaviours are the model's decisions; the session only carries them out: it executes the
actions the model emits (starting to act once an instruction was heard, or not acting when it
rejects one), passes its speech on while acting, holds the arm once it says "Action Cancelled"
until the user speaks again, and emits dummy actions in speech-only mode.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch

from sa_moe.model import decode
from sa_moe.sequence import (
    BlockEvents,
    BlockParser,
    EpisodeTimeline,
    HistoryPolicy,
    SequenceBuilder,
    dummy_action_ids,
)
from sa_moe.sequence import tokens as tk

from .latency import STAGES, StageClock
from .parts import DuplexParts, RuntimeSetupError

Backend = Literal["incremental", "reprefill"]
CANCEL_PHRASE = "action cancelled"


@dataclass
class BlockInput:
    """One block of input: audio [S] (or [B, S]) float in [-1, 1] at 16 kHz, S = the block's
    samples; frames: image segment name -> uint8 [H, W, 3] (or [B, H, W, 3])."""

    audio: np.ndarray | torch.Tensor
    frames: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class ItemOutput:
    """What one batch item said and did in one block.

    text: the words said (empty when silent); text_ids: generated ids of the text segment,
    markers included; hidden: [n_words, hidden] speech-expert last-layer states at the text
    positions (for a speech synthesizer); action_ids: generated ids of the action segment;
    actions: [T, D] actions to execute (un-normalised), or None when the arm holds; acting: the
    model emitted a real (non-dummy) action chunk; cancelled: the arm is held after "Action
    Cancelled"; problems: malformed-output notes (missing <eot>, out-of-range ids...); audio: what
    the session's ``synthesizer`` made of the words (None when silent or without one).
    """

    text: str
    text_ids: list[int]
    silence: bool
    answer_ended: bool
    hidden: torch.Tensor
    action_ids: list[int]
    actions: np.ndarray | None
    acting: bool
    cancelled: bool
    problems: list[str]
    audio: np.ndarray | None = None


@dataclass
class BlockOutput:
    """One block's outputs: per-item results, per-stage seconds and the real-time factor."""

    block: int
    items: list[ItemOutput]
    timings: dict[str, float]
    block_seconds: float

    @property
    def compute_seconds(self) -> float:
        return float(sum(self.timings.values()))

    @property
    def realtime_factor(self) -> float:
        """Compute time / block duration (< 1: faster than real time)."""
        return self.compute_seconds / self.block_seconds

    @property
    def overran(self) -> bool:
        return self.realtime_factor > 1.0


class DuplexSession:
    """Block-by-block streaming over one model (``with session.streaming(batch): ...``).

    backend: "incremental" (unified KV cache, history windows by eviction) or "reprefill"
    (whole context rebuilt each block; batch size 1). task: the system prompt (``default``,
    ``asr``, ``qa``, ``vqa``). temperature 0 = greedy. constrain_actions: restrict action
    decoding to FAST ids + ``<eoa>``. max_action_tokens: FAST ids decoded per block at most.
    synthesizer: the speech-output hook, ``(words, hidden [n_words, hidden]) -> waveform``, called
    for every block that says something (stage 3 connects a trained synthesizer here; the
    hidden states are the speech expert's last-layer states at the word positions).
    """

    def __init__(
        self,
        parts: DuplexParts,
        *,
        backend: Backend = "incremental",
        task: str = "default",
        temperature: float = 0.0,
        top_k: int | None = None,
        seed: int = 0,
        constrain_actions: bool = True,
        max_action_tokens: int = 64,
        apply_history: bool = True,
        cancel_phrase: str = CANCEL_PHRASE,
        speech_threshold: float = 0.02,
        synthesizer: Callable[[str, torch.Tensor], np.ndarray] | None = None,
    ) -> None:
        if backend not in ("incremental", "reprefill"):
            raise RuntimeSetupError(
                f"backend must be 'incremental' or 'reprefill', got {backend!r}"
            )
        self.p = parts
        self.backend = backend
        self.task = task
        self.temperature = temperature
        self.top_k = top_k
        self.seed = seed
        self.constrain_actions = constrain_actions
        self.max_action_tokens = max_action_tokens
        self.cancel_phrase = cancel_phrase.lower()
        self.speech_threshold = speech_threshold
        self.synthesizer = synthesizer
        lay = parts.layout
        self.layout = lay
        self.speech_only = lay.mode == "speech_only"
        self.text_seg = next(s for s in lay.output_segments if s.modality == "text")
        self.action_seg = next((s for s in lay.output_segments if s.modality == "action"), None)
        self.image_segs = [s for s in lay.segments if s.modality == "image" and lay.is_active(s)]
        self.speech_seg = next(s for s in lay.segments if s.modality == "speech")
        self.policy = HistoryPolicy.from_layout(lay)
        self.apply_history = apply_history
        fill = {}
        self.dummy_ids: tuple[int, ...] = ()
        if self.action_seg is not None and parts.action_tokenizer is not None:
            tok = parts.action_tokenizer
            norm = getattr(tok, "normalizer", None)
            self.dummy_ids = tuple(
                dummy_action_ids(
                    self.action_seg,
                    tok.encode,
                    parts.action_map.to_expert,
                    norm.normalize if norm is not None else None,
                )
            )
            fill[self.action_seg.name] = self.dummy_ids
        self.builder = SequenceBuilder(
            lay, parts.token_ids, fill_ids=fill, padding_side="left", apply_history=apply_history
        )
        self.parser = BlockParser(
            lay,
            parts.token_ids,
            action_tokenizer=parts.action_tokenizer,
            action_map=parts.action_map,
            action_dim=parts.action_dim,
        )
        # ids and routes of the tokens the session forces or stops on
        t, a = self.text_seg.name, self.action_seg.name if self.action_seg else None
        self.e_text = parts.segment_expert(t)
        self.eot = parts.special(t, tk.TEXT_END)
        self.silence = parts.special(t, tk.SILENCE)
        self.tag_text = lay.tag(t)
        self.text_allowed = parts.text_allowed_ids(t)
        if a is not None:
            self.e_action = parts.segment_expert(a)
            self.boa = parts.special(a, tk.ACTION_START)
            self.eoa = parts.special(a, tk.ACTION_END)
            self.tag_action = lay.tag(a)
            self.action_allowed = parts.action_allowed_ids() if constrain_actions else None
        self._batch = 0
        self.reset()

    # ---- streaming protocol -----------------------------------------------------------------
    @contextlib.contextmanager
    def streaming(self, batch_size: int = 1) -> Iterator[DuplexSession]:
        """``with session.streaming(B):`` starts a fresh stream of B items and ends it after."""
        self.reset(batch_size)
        try:
            yield self
        finally:
            self.reset(self._batch)

    def reset(self, batch_size: int | None = None) -> None:
        """Forget the stream: cache, encoder state, history, behaviour state."""
        b = batch_size or self._batch or 1
        if self.backend == "reprefill" and b != 1:
            raise RuntimeSetupError("the re-prefill backend runs batch size 1 (as the authors')")
        self._batch = b
        self.block = 0
        self.cache = self.p.model.new_cache(b)
        self.p.speech.reset(b)
        self.pending: list[tuple[int, int, int]] = []  # rows to feed with the next block
        self.events: list[list[BlockEvents]] = [[] for _ in range(b)]
        self.audio_history: list[torch.Tensor] = []
        self.answer = ["" for _ in range(b)]
        self.cancelled = [False] * b
        # after a cancel: 0 = wait for the user to fall silent, 1 = wait for new speech,
        # 2 = new speech under way; its end releases the arm
        self.resume_stage = [0] * b
        self.generator = torch.Generator().manual_seed(self.seed)

    # ---- one block --------------------------------------------------------------------------
    @torch.no_grad()
    def step(self, inputs: BlockInput) -> BlockOutput:
        """Consume one block of audio and frames; return what the model says and does."""
        clock = StageClock()
        b = self._batch
        audio = torch.as_tensor(np.asarray(inputs.audio), dtype=torch.float32)
        audio = audio[None] if audio.ndim == 1 else audio
        if audio.shape[0] != b:
            raise ValueError(
                f"block {self.block}: audio has batch {audio.shape[0]}, the stream has {b}; "
                "start the stream with streaming(batch_size)"
            )
        with clock("encode"):
            speech = self._speech_embeddings(audio)
            images = self._image_ids(inputs.frames)
        events = [
            BlockEvents(speech=speech[i], images={k: v[i] for k, v in images.items()})
            for i in range(b)
        ]
        with clock("prefill"):
            logits = (
                self._prefill_incremental(events)
                if self.backend == "incremental"
                else self._prefill_reprefill(events)
            )
        with clock("text_decode"):
            text = self._decode_text(logits)
        with clock("action_decode"):
            actions = self._decode_actions(text)
        with clock("evict"):
            if self.backend == "incremental" and self.apply_history:
                self.cache.evict(lambda m: self.policy.keep_rows(m, self.block + 1))
        items = self._finish(events, audio, text, actions)
        out = BlockOutput(self.block, items, clock.seconds, self.layout.block_seconds)
        self.block += 1
        return out

    # ---- inputs -----------------------------------------------------------------------------
    def _speech_embeddings(self, audio: torch.Tensor) -> torch.Tensor:
        sp = self.p.speech
        if self.backend == "incremental":
            return sp.block_embeddings(audio)
        # re-prefill: the authors re-encode the whole utterance every block
        self.audio_history.append(audio)
        whole = sp.utterance_embeddings(torch.cat(self.audio_history, 1), check=False)
        n = self.speech_seg.budget
        for i, ev in enumerate(self.events[0]):
            ev.speech = whole[0, i * n : (i + 1) * n]
        return whole[:, -n:]

    def _image_ids(self, frames: dict[str, np.ndarray]) -> dict[str, list[list[int]]]:
        out: dict[str, list[list[int]]] = {}
        if self.p.image_tokenizer is None:
            return out
        for seg in self.image_segs:
            if seg.name not in frames:
                continue
            img = np.asarray(frames[seg.name])
            img = img[None] if img.ndim == 3 else img
            ids = self.p.image_tokenizer.encode(img).reshape(img.shape[0], -1)
            ids = ids + int(self.p.image_map.offset)
            out[seg.name] = ids.tolist()
        return out

    # ---- prefill ----------------------------------------------------------------------------
    def _block_batch(self, events: list[BlockEvents]) -> dict[str, torch.Tensor]:
        """Rows of this block up to <bot> for every item, stacked; pending rows of the previous
        block (its <eoa>) come first."""
        prompt = self._prompt_ids() if self.block == 0 else None
        parts = []
        for i, ev in enumerate(events):
            start = int(self.cache.next_position[i]) + len(self.pending)
            parts.append(
                self.builder.block_rows(
                    ev, self.block, start, stop_at=self.text_seg.name, prompt_ids=prompt
                )
            )
        cols = {
            k: torch.cat([getattr(p, k) for p in parts])
            for k in ("input_ids", "expert_ids", "position_ids", "embed_mask", "segment_ids")
        }
        cols["block_ids"] = torch.cat([p.block_ids for p in parts])  # -1 = prompt
        embeds: dict[int, torch.Tensor] = {}
        for e in {e for p in parts for e in p.embeds}:
            embeds[e] = torch.cat([p.embeds[e] for p in parts if e in p.embeds])
        if self.pending:
            ids, route, seg = (torch.tensor([list(x)] * len(parts)) for x in zip(*self.pending))
            pos = self.cache.next_position[:, None] + torch.arange(len(self.pending))
            blk = torch.full_like(ids, self.block - 1)
            cols = {
                "input_ids": torch.cat([ids, cols["input_ids"]], 1),
                "expert_ids": torch.cat([route, cols["expert_ids"]], 1),
                "position_ids": torch.cat([pos, cols["position_ids"]], 1),
                "embed_mask": torch.cat(
                    [torch.zeros_like(ids, dtype=torch.bool), cols["embed_mask"]], 1
                ),
                "segment_ids": torch.cat([seg, cols["segment_ids"]], 1),
                "block_ids": torch.cat([blk, cols["block_ids"]], 1),
            }
            self.pending = []
        cols["embeds"] = embeds or None
        return cols

    def _prefill_incremental(self, events: list[BlockEvents]) -> torch.Tensor:
        cols = self._block_batch(events)
        out = self.p.model(cache=self.cache, **cols)
        return self._last_logits(out, cols["expert_ids"], self.e_text)

    def _prefill_reprefill(self, events: list[BlockEvents]) -> torch.Tensor:
        self.events[0].append(events[0])
        tl = EpisodeTimeline(blocks=list(self.events[0]), prompt_ids=self._prompt_ids())
        batch = self.builder.build(tl, upto_block=self.block, prefix_of=self.text_seg.name)
        self.cache = self.p.model.new_cache(1)
        blk = batch.block_ids.clamp(min=-1)
        out = self.p.model(
            **batch.model_inputs(), cache=self.cache, block_ids=blk, segment_ids=batch.segment_ids
        )
        self.cache.next_position[:] = int(batch.position_ids[0, -1]) + 1
        return self._last_logits(out, batch.expert_ids, self.e_text)

    def _prompt_ids(self) -> list[int] | None:
        """The system prompt's ids, or None when the layout has no prompt segment."""
        return None if self.layout.prompt is None else self.p.prompt_ids(self.task)

    @staticmethod
    def _last_logits(out: Any, route: torch.Tensor, expert: int) -> torch.Tensor:
        """Logits [B, V] of each item's last row (which must be routed to ``expert``)."""
        bsz, seq = route.shape
        last = torch.arange(bsz) * seq + seq - 1
        idx = out.index[expert]
        pos = torch.searchsorted(idx, last)
        return out.logits[expert][pos]

    # ---- decoding ---------------------------------------------------------------------------
    def _feed(self, ids: list[list[int]], routes: list[int], tags: list[int], live: torch.Tensor):
        """Feed the same-length rows ``ids`` [B, n] with routes/tags [n]; items not ``live`` are
        padding. Returns the model output."""
        b = self._batch
        t = torch.tensor(ids, dtype=torch.long)
        n = t.shape[1]
        return self.p.model(
            input_ids=t,
            expert_ids=torch.tensor([routes] * b),
            position_ids=self.cache.next_position[:, None] + torch.arange(n),
            attention_mask=live[:, None].expand(b, n).long(),
            cache=self.cache,
            block_ids=torch.full((b, n), self.block),
            segment_ids=torch.tensor([tags] * b),
        )

    def _decode_text(self, logits: torch.Tensor) -> dict[str, Any]:
        b = self._batch
        budget = self.text_seg.budget or 8
        res = decode(
            self.p.model,
            self.cache,
            expert=self.e_text,
            logits=logits,
            max_new_tokens=budget,  # content ids incl. a closing <silence>; <eot> may be forced
            allowed_ids=self.text_allowed,
            stop_ids=[self.eot, self.silence],
            temperature=self.temperature,
            top_k=self.top_k,
            generator=self.generator,
            block=self.block,
            segment=self.tag_text,
        )
        gen = [res.item(i) for i in range(b)]
        problems: list[list[str]] = [[] for _ in range(b)]
        # Close every item's text segment the same way: [..., last] is not fed yet.
        tail: list[list[int]] = []
        for i, g in enumerate(gen):
            last = g[-1]
            if last == self.eot and len(g) == 1:
                problems[i].append("empty text segment: <silence> inserted before <eot>")
                tail.append([self.silence, self.eot])
            elif last == self.eot:
                tail.append([self.eot])
            elif last == self.silence:
                tail.append([self.silence, self.eot])
            else:
                problems[i].append(f"missing <eot> after {len(g)} text ids: <eot> forced")
                tail.append([last, self.eot])
        two = [t for t in tail if len(t) == 2]
        hidden = res.hidden
        if two:  # feed the first of two closing ids (others padded)
            mask = torch.tensor([len(t) == 2 for t in tail])
            out = self._feed([[t[0]] for t in tail], [self.e_text], [self.tag_text], mask)
            h = out.hidden_states[self.e_text]
            for i, g in enumerate(gen):  # a last word fed here gets its hidden state too
                if mask[i] and tail[i][0] != self.silence and len(g) <= hidden.shape[1]:
                    hidden[i, len(g) - 1] = h[i]
        text_ids = []
        for g, t in zip(gen, tail, strict=True):
            text_ids.append(g[:-1] + t)  # g's last id is the first of the closing ids
        return {"ids": text_ids, "hidden": hidden, "problems": problems}

    def _decode_actions(self, text: dict[str, Any]) -> dict[str, Any]:
        b = self._batch
        live = torch.ones(b, dtype=torch.bool)
        if self.action_seg is None:
            self._feed([[self.eot]] * b, [self.e_text], [self.tag_text], live)
            return {"ids": [[] for _ in range(b)], "problems": [[] for _ in range(b)]}
        if self.speech_only:  # dummy actions, forced
            ids = [self.eot, self.boa, *self.dummy_ids, self.eoa]
            routes = [self.e_text] + [self.e_action] * (len(ids) - 1)
            tags = [self.tag_text] + [self.tag_action] * (len(ids) - 1)
            self._feed([ids] * b, routes, tags, live)
            return {
                "ids": [list(self.dummy_ids) + [self.eoa] for _ in range(b)],
                "problems": [[] for _ in range(b)],
            }
        out = self._feed(
            [[self.eot, self.boa]] * b,
            [self.e_text, self.e_action],
            [self.tag_text, self.tag_action],
            live,
        )
        logits = self._last_logits(
            out, torch.tensor([[self.e_text, self.e_action]] * b), self.e_action
        )
        res = decode(
            self.p.model,
            self.cache,
            expert=self.e_action,
            logits=logits,
            max_new_tokens=self.max_action_tokens,
            allowed_ids=self.action_allowed,
            stop_ids=[self.eoa],
            temperature=self.temperature,
            top_k=self.top_k,
            generator=self.generator,
            block=self.block,
            segment=self.tag_action,
        )
        gen = [res.item(i) for i in range(b)]
        problems: list[list[str]] = [[] for _ in range(b)]
        needs_last = torch.tensor([g[-1] != self.eoa for g in gen])
        if bool(needs_last.any()):
            self._feed([[g[-1]] for g in gen], [self.e_action], [self.tag_action], needs_last)
            for i in needs_last.nonzero()[:, 0].tolist():
                problems[i].append(f"missing <eoa> after {len(gen[i])} action ids: <eoa> forced")
        if self.backend == "incremental":  # <eoa> goes in with the next block's rows
            self.pending = [(self.eoa, self.e_action, self.tag_action)]
        ids = [g if g[-1] == self.eoa else g + [self.eoa] for g in gen]
        return {"ids": ids, "problems": problems}

    # ---- outputs and behaviours -------------------------------------------------------------
    def _finish(self, events, audio, text, actions) -> list[ItemOutput]:
        items = []
        heard = audio.abs().amax(1) > self.speech_threshold
        for i in range(self._batch):
            t_ids, a_ids = text["ids"][i], actions["ids"][i]
            parse = self.parser.parse(
                t_ids, [self.boa, *a_ids] if self.action_seg else None, block=self.block
            )
            words = [x for x in t_ids if x not in (self.eot, self.silence)]
            said = self.p.text_tokenizer.decode(words).strip() if words else ""
            problems = text["problems"][i] + actions["problems"][i] + list(parse.problems)
            n_words = len(words)
            hidden = text["hidden"][i, :n_words]
            # the re-prefill backend rebuilds its context from these events
            ev = events[i]
            ev.text_ids = tuple(words)
            ev.silence = t_ids[-2] == self.silence if len(t_ids) >= 2 else True
            if not ev.text_ids:
                ev.silence = True
            fast_like = a_ids[:-1]
            ev.action_ids = None if self.speech_only else tuple(fast_like)
            # behaviours: a newly said cancel phrase holds the arm until the user has spoken again
            before = self._cancel_count(self.answer[i])
            self.answer[i] = (self.answer[i] + " " + said).strip() if said else self.answer[i]
            if self._cancel_count(self.answer[i]) > before:
                self.cancelled[i], self.resume_stage[i] = True, 0
            elif self.cancelled[i]:
                speaking = bool(heard[i])
                stage = self.resume_stage[i]
                if stage == 0 and not speaking:
                    self.resume_stage[i] = 1
                elif stage == 1 and speaking:
                    self.resume_stage[i] = 2
                elif stage == 2 and not speaking:
                    self.cancelled[i] = False
            if parse.answer_ended or ev.silence:
                self.answer[i] = ""
            is_dummy = self.speech_only or tuple(fast_like) == self.dummy_ids or not fast_like
            act = None
            if not is_dummy and not self.cancelled[i] and parse.actions is not None:
                act = self._unnormalize(parse.actions)
            items.append(
                ItemOutput(
                    text=said,
                    text_ids=t_ids,
                    silence=ev.silence and not said,
                    answer_ended=parse.answer_ended,
                    hidden=hidden,
                    action_ids=a_ids,
                    actions=act,
                    acting=act is not None,
                    cancelled=self.cancelled[i],
                    problems=problems,
                    audio=self.synthesizer(said, hidden) if said and self.synthesizer else None,
                )
            )
        return items

    def _cancel_count(self, answer: str) -> int:
        return " ".join(answer.lower().split()).count(self.cancel_phrase)

    def _unnormalize(self, actions: np.ndarray) -> np.ndarray:
        tok = self.p.action_tokenizer
        norm = getattr(tok, "normalizer", None)
        out = norm.unnormalize(actions) if norm is not None else np.asarray(actions)
        out = np.array(out, dtype=np.float64)
        out[:, -1] = np.where(out[:, -1] > 0, 1.0, -1.0)  # gripper binarised to +-1
        return out


__all__ = ["STAGES", "BlockInput", "BlockOutput", "DuplexSession", "ItemOutput"]
