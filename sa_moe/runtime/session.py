"""DuplexSession: one time block in, what the model says and does out.

Per block: every input segment's modality encodes its stream (the user's audio, a camera, a
force/torque series: whatever its ``source`` names) into content; the backend feeds the block's
rows up to the first output segment's start token; the output segments are decoded in layout
order (``OutputDecoder``) and each modality decodes its ids (words, actions); the backend ends the
block (history windows by eviction). No line here knows a modality by name: the layout, the
``System``'s bound modalities and the env's declared keys say everything.

The behaviours are the model's decisions; the session only carries them out: it executes the
actions the model emits, passes its words on while acting, and holds the arm once it says
"Action Cancelled" until the user has spoken again (``behaviour.BargeIn``).
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np
import torch

from sa_moe.errors import StreamError
from sa_moe.modality import AUDIO, Decoded, Modality
from sa_moe.sequence import BlockEvents, HistoryPolicy

from .backends import Backend, IncrementalBackend, ReprefillBackend
from .behaviour import CANCEL_PHRASE
from .blocks import BlockInput, BlockOutput, ItemOutput
from .decoder import OutputDecoder, output_specs
from .errors import RuntimeSetupError
from .latency import STAGES, StageClock
from .state import StreamState


class DuplexSession:
    """Block-by-block streaming over a built ``System`` (``with session.streaming(batch): ...``).

    backend: "incremental", "reprefill" or a ``Backend``. task: the system prompt (``default``,
    ``asr``, ``qa``, ``vqa``). temperature 0 = greedy. max_action_tokens: ids decoded per block
    at most for a segment budgeted in frames. speech_output: the model's voice,
    ``(words, hidden [n_words, hidden]) -> waveform``, called for every block that says something.
    context_blocks: keep at most this many blocks of every segment in context (``None``: the
    layout's windows, speech and text forever as released): a long session's per-block cost and
    cache then stay flat (``HistoryPolicy.capped``).
    """

    def __init__(
        self,
        system: Any,
        *,
        backend: str | Backend = "incremental",
        task: str = "default",
        temperature: float = 0.0,
        top_k: int | None = None,
        seed: int = 0,
        max_action_tokens: int = 64,
        apply_history: bool = True,
        cancel_phrase: str = CANCEL_PHRASE,
        speech_threshold: float = 0.02,
        speech_output: Callable[[str, torch.Tensor], np.ndarray] | None = None,
        context_blocks: int | None = None,
    ) -> None:
        missing = [k for k in ("model", "layout", "token_ids") if getattr(system, k, None) is None]
        if missing:
            raise RuntimeSetupError(
                f"the system has no {', '.join(missing)}; build the whole experiment "
                "(sa_moe.build.build(cfg) without parts=...)"
            )
        self.system, self.layout = system, system.layout
        lay = self.layout
        if not lay.output_segments:
            raise RuntimeSetupError(f"layout {lay.name!r} has no output segment to decode")
        self.first_output = lay.output_segments[0].name
        self.first_route = lay.expert_index(lay.output_segments[0].expert)
        self.prompt = None
        if lay.prompt is not None:
            if task not in system.prompt_ids:
                raise RuntimeSetupError(
                    f"no system prompt for task {task!r}; known: {sorted(system.prompt_ids)}"
                )
            self.prompt = system.prompt_ids[task]
        self.task, self.seed = task, seed
        self.cancel_phrase, self.speech_threshold = cancel_phrase.lower(), speech_threshold
        self.speech_output = speech_output
        #: whether the hook takes ``item`` (a batched voice); a plain ``(words, hidden)``
        #: callable speaks for batch 1 only (``reset`` refuses more)
        self._hook_items = _takes_item(speech_output)
        self.policy = HistoryPolicy.from_layout(lay)
        if context_blocks is not None:
            try:
                self.policy = self.policy.capped(context_blocks)
            except ValueError as exc:
                raise RuntimeSetupError(
                    f"context_blocks={context_blocks!r}: {exc} (run.context_blocks=null keeps "
                    "the layout's history)"
                ) from None
        self.context_blocks = context_blocks
        self.builder = system.sequence_builder(padding_side="left", apply_history=apply_history)
        self.builder.policy = self.policy  # the re-prefill context follows the same rule
        self.inputs = []  # (segment, modality, source) of every live input stream
        #: active input segments that no modality feeds (they hold their fill every block)
        self.unfed: list[str] = []
        for seg in lay.segments:
            if seg.is_output or not lay.is_active(seg):
                continue
            mod = system.modality(seg.name)
            src = mod.source(seg) if mod is not None else None
            if src is not None:
                self.inputs.append((seg, mod, src))
            elif mod is None:
                self.unfed.append(seg.name)
        self._reencoding = {
            seg.name for seg, mod, _ in self.inputs if type(mod).reencode is not Modality.reencode
        }
        if self.unfed:
            warnings.warn(
                f"input segment(s) {self.unfed} have no modality in this system (no "
                "modalities.<name> for their kind): they hold their fill in every block",
                stacklevel=2,
            )
        sampling = {"temperature": temperature, "top_k": top_k}
        self.decoder = OutputDecoder(system, output_specs(system, max_action_tokens), sampling)
        if isinstance(backend, str):
            known = {"incremental": lambda: IncrementalBackend(self, apply_history),
                     "reprefill": lambda: ReprefillBackend(self)}  # fmt: skip
            if backend not in known:
                raise RuntimeSetupError(
                    f"backend must be 'incremental' or 'reprefill', got {backend!r}"
                )
            backend = known[backend]()
        self.backend: Backend = backend
        self.reset(1)

    @property
    def series_keys(self) -> list[str]:
        """Observation keys read as the series of a block's control steps (the loop collects)."""
        return [src.key for _, _, src in self.inputs if src.series]

    @property
    def observation_keys(self) -> list[str]:
        """Every observation key an input segment reads."""
        return [src.key for _, _, src in self.inputs if src.key != AUDIO]

    # ---- streaming protocol -----------------------------------------------------------------
    @contextlib.contextmanager
    def streaming(self, batch_size: int = 1) -> Iterator[DuplexSession]:
        """``with session.streaming(B):`` starts a fresh stream of B items and ends it after."""
        self.reset(batch_size)
        try:
            yield self
        finally:
            self.reset(self.state.batch)

    def reset(self, batch_size: int | None = None) -> None:
        """Forget the stream: cache, every modality's streaming state, behaviour."""
        b = self.state.batch if batch_size is None else batch_size
        if not isinstance(b, int) or isinstance(b, bool) or b < 1:
            raise RuntimeSetupError(
                f"batch_size must be an int >= 1 (streams in the batch), got {batch_size!r}"
            )
        self.backend.check_batch(b)
        so = self.speech_output
        if so is not None:
            if callable(getattr(so, "start", None)):  # a streaming voice: a new stream too
                so.start(b, block_seconds=self.layout.block_seconds)
            elif b > 1 and not self._hook_items:
                raise RuntimeSetupError(
                    f"batch_size={b}: the speech_output hook {type(so).__name__} takes (words, "
                    "hidden) and speaks for one stream; give it an `item` argument, or run "
                    "batch_size=1"
                )
        cache = self.system.model.new_cache(b)
        keep = bool(getattr(self.backend, "needs_history", False))
        self.state = StreamState.fresh(b, cache, self.seed, keep_events=keep)
        for _, mod, _ in self.inputs:
            mod.reset(b)

    def snapshot(self) -> tuple[StreamState, list[Any]]:
        """The whole streaming state (cache, queues, behaviour, every modality's state), copied:
        ``restore`` it to continue from here again."""
        return self.state.fork(), [mod.get_streaming_state() for _, mod, _ in self.inputs]

    def restore(self, snap: tuple[StreamState, list[Any]]) -> None:
        """Continue from a ``snapshot`` (which stays usable for another restore)."""
        state, mods = snap
        self.state = state.fork()
        for (_, mod, _), m in zip(self.inputs, mods, strict=True):
            mod.set_streaming_state(m)

    @property
    def block(self) -> int:
        return self.state.block

    @property
    def cache(self) -> Any:
        return self.state.cache

    def reencodable(self, state: StreamState) -> list[tuple[Any, Any, list[Any]]]:
        """(segment, modality, raw blocks so far) of every input stream (re-prefill)."""
        return [
            (seg, mod, [r[seg.name] for r in state.raws])
            for seg, mod, _ in self.inputs
            if seg.name in self._reencoding
        ]

    # ---- one block --------------------------------------------------------------------------
    @torch.no_grad()
    def step(self, inputs: BlockInput) -> BlockOutput:
        """Consume one block of the user's audio and the observations; return what the model
        says and does."""
        clock, st = StageClock(), self.state
        if not isinstance(inputs, BlockInput):
            raise StreamError(
                f"block {st.block}: step takes a BlockInput(audio, obs), got "
                f"{type(inputs).__name__}; wrap it: session.step(BlockInput(audio, obs))"
            )
        if not isinstance(inputs.obs, Mapping):
            raise StreamError(
                f"block {st.block}: BlockInput.obs must be a mapping of observation key -> "
                f"array, got {type(inputs.obs).__name__}; give {{}} when the layout reads none"
            )
        audio = self._audio(inputs.audio)
        raws = {seg.name: self._raw(seg, src, inputs, audio) for seg, _, src in self.inputs}
        self._check_frame_shapes(inputs)
        with clock("encode"):
            content = {seg.name: mod.encode(seg, raws[seg.name], block=st.block)
                       for seg, mod, _ in self.inputs}  # fmt: skip
            events = [BlockEvents({k: v[i] for k, v in content.items()}) for i in range(st.batch)]
            if st.events:  # only streams whose modality re-encodes (the re-prefill baseline)
                st.raws.append({k: v for k, v in raws.items() if k in self._reencoding})
            self.backend.reencode(st, events)
        with clock("prefill"):
            logits = self.backend.prefill(st, events)
        with clock("decode"):
            decoded = self.decoder(st, logits)
        with clock("evict"):
            self.backend.end_block(st)
        after = getattr(self.backend, "after_block", None)
        if callable(after):  # untimed housekeeping (the re-prefill baseline's heap)
            after(st)
        heard = (audio.abs().amax(1) > self.speech_threshold).tolist()
        items = [self._item(st, i, decoded[i], events[i], heard[i]) for i in range(st.batch)]
        out = BlockOutput(st.block, items, clock.seconds, self.layout.block_seconds)
        st.block += 1
        return out

    def _check_frame_shapes(self, inputs: BlockInput) -> None:
        """A camera's frames keep the size of the stream's first block: a frame of another size
        would be tokenized into another number of rows, silently."""
        st, seen = self.state, self.state.frame_shapes
        now = {}
        for seg, _, src in self.inputs:
            if src.key == AUDIO or src.series:
                continue
            shape = tuple(np.shape(inputs.obs[src.key]))
            if src.key in seen and seen[src.key] != shape:
                raise StreamError(
                    f"block {st.block}: observation {src.key!r} (segment {seg.name!r}) has shape "
                    f"{shape}, the stream started with {seen[src.key]}; keep one camera size "
                    "per stream (resize the frames, or start a new stream with reset())"
                )
            now[src.key] = shape
        for k, v in now.items():
            seen.setdefault(k, v)

    def _audio(self, audio: Any) -> torch.Tensor:
        x = audio if isinstance(audio, torch.Tensor) else np.asarray(audio)
        kind = x.dtype.kind if isinstance(x, np.ndarray) else "c" if x.is_complex() else "f"
        if kind not in "fiu":
            raise StreamError(
                f"block {self.state.block}: audio is {type(audio).__name__} of dtype {x.dtype}; "
                "give float32 samples [samples] (or [B, samples]) in [-1, 1] at 16 kHz, "
                "np.zeros(n, np.float32) for a silent block"
            )
        a = torch.as_tensor(x, dtype=torch.float32)
        a = a[None] if a.ndim == 1 else a
        if a.ndim != 2 or a.shape[0] != self.state.batch:
            raise StreamError(
                f"block {self.state.block}: audio has shape {tuple(a.shape)}; the stream has "
                f"{self.state.batch} item(s): give [samples] or [{self.state.batch}, samples] "
                "(start the stream with streaming(batch_size))"
            )
        return a

    def _raw(self, seg: Any, src: Any, inputs: BlockInput, audio: torch.Tensor) -> Any:
        if src.key == AUDIO:
            return audio
        if src.key not in inputs.obs:
            raise StreamError(
                f"block {self.state.block}: segment {seg.name!r} reads observation "
                f"{src.key!r}, which this block does not have (it has {sorted(inputs.obs)}); "
                "give it in BlockInput.obs or remap the modality's source"
            )
        x = np.asarray(inputs.obs[src.key])
        return x[None] if self.state.batch == 1 else x

    def _item(self, st: StreamState, i: int, dec: dict[str, Decoded], ev, heard: bool):
        said = " ".join(d.words for d in dec.values() if d.words)
        speaking = next((d for d in dec.values() if d.words), None)
        chunk = next((d for d in dec.values() if d.actions is not None and not d.is_fill), None)
        ended = any(d.ended for d in dec.values())
        if st.events:  # the re-prefill backend rebuilds its context from these
            outs = {
                n: d.ids for n, d in dec.items() if self.layout.is_active(self.layout.segment(n))
            }
            st.events[i].append(BlockEvents({**ev.content, **outs}))
        st.behaviour[i].step(said, ended or not said, heard, self.cancel_phrase)
        held = st.behaviour[i].held
        actions = None if chunk is None or held else chunk.actions
        hidden = speaking.hidden if speaking is not None else None
        audio = None
        if said and self.speech_output is not None:
            audio = (
                self.speech_output(said, hidden, item=i)
                if self._hook_items
                else self.speech_output(said, hidden)
            )
        return ItemOutput(
            outputs=dec,
            text=said,
            silence=not said,
            answer_ended=ended,
            hidden=hidden,
            actions=actions,
            acting=actions is not None,
            cancelled=held,
            problems=[p for d in dec.values() for p in d.problems],
            audio=audio,
        )


__all__ = ["STAGES", "BlockInput", "BlockOutput", "DuplexSession", "ItemOutput"]


def _takes_item(hook: Any) -> bool:
    """Whether ``hook(words, hidden, item=i)`` is accepted (a ``SpeechOutput`` or a callable
    with an ``item`` parameter)."""
    if hook is None:
        return False
    import inspect

    try:
        params = inspect.signature(hook).parameters
    except (TypeError, ValueError):
        return False
    return "item" in params or any(p.kind is p.VAR_KEYWORD for p in params.values())
