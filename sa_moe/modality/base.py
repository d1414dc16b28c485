"""The modality interface: one registered object from a raw stream to tokens and back.

A modality plugin (registered through ``sa_moe_register_modalities``) is a class with a ``spec``
(``ModalitySpec``: boundary tokens, unit, ids or embeddings, default expert role) whose instances,
built from a config node, carry one segment kind through the whole data path:

- **where its stream comes from**: ``source(segment) -> StreamSource`` names the user's audio
  channel (``"audio"``) or an environment observation key, and whether a block is the latest
  reading (a camera frame) or every reading of the block's control steps (a force/torque series);
- **how one block is encoded**: ``encode(segment, raw [B, ...]) -> [content per item]`` (token ids in
  the expert's vocabulary, or embeddings ``[n, hidden]``), with its own streaming state
  (``reset(batch_size)``); ``reencode`` re-encodes a whole stream (the re-prefill baseline);
- **how output ids are decoded**: ``allowed_ids`` / ``stop_markers`` constrain generation and
  ``decode(segment, ids) -> Decoded`` turns them into words or actions with every repair named;
- **its pre/post steps**: ``pipeline`` is an explicit, ordered, inspectable list of ``Step``s
  (normalisation, vocabulary offsets and id mappings, gripper binarisation), in the manner of
  LeRobot's processor pipelines; ``sa-moe describe`` prints it;
- **how a recorded episode trains it** (``sa_moe.data.timeline``): ``recorded_source`` finds an
  input's stream in an episode (its camera roles), ``target_source`` names where an output
  segment's targets are recorded (``"answers"``: the timed answers; ``"actions"`` or an
  observation key: a series per control step), ``resample`` turns a block's control steps into
  the segment's frames, and ``target(segment, raw) -> ids`` gives the label ids;
- **what its frozen parts produce** (``sa_moe.data.cache``): ``frozen`` runs the parts that do not
  train (a tokenizer, a frozen encoder) into plain arrays in their own id space,
  ``cache_fingerprint`` names those parts by SHA-256, and ``from_frozen`` does the rest (the
  vocabulary mapping, a trainable adapter): ``from_frozen(frozen(raw))`` equals ``encode(raw)``
  for inputs and ``target(raw)`` for outputs. A modality without them is encoded from its raw
  stream every time.

Binding happens once, in ``sa_moe.build`` (``prepare`` before the layout's special tokens are
added, ``bind`` after, ``bind_env`` when an env is built), so the runtime reads no config and
never switches on a modality's name.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import torch

from sa_moe.errors import SaMoeError
from sa_moe.sequence.layout import Segment, TimeBlockLayout
from sa_moe.sequence.modality import ModalitySpec
from sa_moe.sequence.tokens import SpecialTokenIds

#: the user's audio channel: ``BlockInput.audio`` (``RecordedEpisode.audio``)
AUDIO = "audio"
#: an output segment's recorded targets: the episode's timed answers (``RecordedEpisode.answers``)
ANSWERS = "answers"
#: an output segment's recorded targets: the actions of every control step (``.actions``)
ACTIONS = "actions"

Content = list[int] | torch.Tensor | int
#: what a modality's frozen parts make of one raw value: named plain arrays (tokenizer ids in the
#: tokenizer's own id space, fbank or frozen-encoder features)
Frozen = dict[str, np.ndarray]


def fingerprint(*parts: Any) -> str:
    """SHA-256 (hex) of ``parts``, for ``Modality.cache_fingerprint``.

    Tensors and arrays hash their dtype, shape and bytes; ``nn.Module``s their ``state_dict``
    (sorted by name); mappings their sorted items; lists and tuples their items; strings and bytes
    themselves; anything else its ``json.dumps`` (``repr`` when not JSON-able).
    """
    h = hashlib.sha256()

    def feed(x: Any) -> None:
        if isinstance(x, torch.nn.Module):
            x = x.state_dict()
        if isinstance(x, torch.Tensor):
            x = x.detach().cpu()
            if x.dtype == torch.bfloat16:
                x = x.float()
            x = x.numpy()
        if isinstance(x, np.ndarray):
            a = np.ascontiguousarray(x)
            h.update(f"array {a.dtype.str} {a.shape}:".encode())
            h.update(a.tobytes())
        elif isinstance(x, Mapping):
            h.update(f"map {len(x)}:".encode())
            for k in sorted(x, key=str):
                feed(str(k))
                feed(x[k])
        elif isinstance(x, list | tuple):
            h.update(f"seq {len(x)}:".encode())
            for v in x:
                feed(v)
        elif isinstance(x, bytes):
            h.update(b"bytes %d:" % len(x) + x)
        elif isinstance(x, str):
            b = x.encode()
            h.update(b"str %d:" % len(b) + b)
        else:
            try:
                h.update(("json:" + json.dumps(x, sort_keys=True)).encode())
            except TypeError:
                h.update(("repr:" + repr(x)).encode())

    for p in parts:
        feed(p)
    return h.hexdigest()


class ModalityError(SaMoeError, ValueError):
    """A modality that cannot be bound or used as configured (names it and the way out)."""


@dataclass(frozen=True)
class Step:
    """One named pre/post processing step: ``forward`` on the way in, ``inverse`` on the way out.

    info: its parameters in words (shown by ``sa-moe describe``).
    """

    name: str
    forward: Callable[[Any], Any] | None = None
    inverse: Callable[[Any], Any] | None = None
    info: str = ""

    def __repr__(self) -> str:
        arrows = ("->" if self.forward else "") + ("<-" if self.inverse else "")
        return f"{self.name}[{arrows}]({self.info})"


@dataclass(frozen=True)
class Pipeline:
    """An ordered list of ``Step``s; ``encode`` runs the forwards in order, ``decode`` the inverses
    in reverse order (steps without one are skipped in that direction)."""

    steps: tuple[Step, ...] = ()

    def encode(self, x: Any) -> Any:
        for s in self.steps:
            if s.forward is not None:
                x = s.forward(x)
        return x

    def decode(self, x: Any) -> Any:
        for s in reversed(self.steps):
            if s.inverse is not None:
                x = s.inverse(x)
        return x

    def names(self) -> list[str]:
        """Step names in order."""
        return [s.name for s in self.steps]

    def __repr__(self) -> str:
        return " | ".join(repr(s) for s in self.steps) or "(no steps)"


@dataclass(frozen=True)
class StreamSource:
    """Where an input segment's raw stream comes from.

    key: ``"audio"`` (the user's channel) or an observation key of the env.
    series: False = the latest observation of the block (a camera frame); True = the readings of
        every control step of the block, concatenated along axis 0 (``[steps * rows, ...]``).
    """

    key: str
    series: bool = False


@dataclass
class Decoded:
    """What one output segment of one block means.

    ids: the content ids (expert vocabulary, markers included); words: what the user hears ('' if
    nothing); actions: [T, D] what the robot does (None: nothing to execute); is_fill: the content
    is the segment's fill (silence, the dummy action); ended: an answer ended in this block;
    value: anything else a plugin's output carries; problems: every repair, named;
    hidden: [n, hidden] last-layer states at the leading content positions (set by the runtime).
    """

    ids: list[int]
    words: str = ""
    actions: np.ndarray | None = None
    is_fill: bool = False
    ended: bool = False
    value: Any = None
    problems: list[str] = field(default_factory=list)
    hidden: torch.Tensor | None = None


@dataclass
class BindContext:
    """What a modality sees when ``sa_moe.build`` binds it.

    segments: the layout's segments of this modality; experts: name -> ``Expert``;
    token_ids: the layout's special token ids (None in ``prepare``, before they are added).
    """

    layout: TimeBlockLayout
    segments: tuple[Segment, ...]
    experts: Mapping[str, Any]
    token_ids: SpecialTokenIds | None = None


class Modality:
    """Base class of modality plugins (subclass it; override what the modality does).

    An input modality overrides ``source`` and ``encode`` (and ``reset``/``reencode`` when it keeps
    streaming state); an output modality overrides ``allowed_ids``, ``decode`` and, if its segment
    fills with a value, ``fill_ids``. ``id_ranges`` reports which expert ids its content uses, so
    the build can prove the text, special, image and action ranges disjoint. To train from
    recorded episodes an output modality overrides ``target_source`` and ``target`` (or
    ``frozen`` + ``from_frozen``); an input modality needs nothing more than ``source`` and
    ``encode``, and gets its tokenized cache by overriding ``frozen``, ``from_frozen`` and
    ``cache_fingerprint``.
    """

    spec: ClassVar[ModalitySpec]

    # ---- binding ------------------------------------------------------------------------------
    def prepare(self, ctx: BindContext) -> None:
        """Before the special tokens are added: e.g. give experts a shared tokenizer."""

    def bind(self, ctx: BindContext) -> None:
        """After the special tokens are added: compute id mappings, fills, allowed ids."""
        self.ctx = ctx

    def bind_env(self, env: Any) -> None:
        """When an env is built: read its camera keys, observation rates."""

    def id_ranges(self) -> dict[str, list[tuple[int, int, str]]]:
        """expert -> ``[(first, last, what)]`` expert ids this modality's content uses."""
        return {}

    @property
    def pipeline(self) -> Pipeline:
        """The explicit pre/post steps (for inspection; ``encode``/``decode`` run them)."""
        return Pipeline()

    # ---- input side ---------------------------------------------------------------------------
    def source(self, segment: Segment) -> StreamSource | None:
        """Where ``segment``'s stream comes from (None: no stream; the segment holds its fill)."""
        return None

    def reset(self, batch_size: int) -> None:
        """Forget the streaming state; a stream of ``batch_size`` items starts."""

    def get_streaming_state(self) -> Any:
        """A copy of the streaming state (for ``DuplexSession.snapshot``); None when stateless."""
        return None

    def set_streaming_state(self, state: Any) -> None:
        """Restore what ``get_streaming_state`` returned."""

    def encode(self, segment: Segment, raw: Any, *, block: int) -> list[Content]:
        """One block of the raw stream [B, ...] -> content per item (ids or [n, hidden])."""
        raise ModalityError(
            f"modality {self.spec.name!r} ({type(self).__name__}) encodes no input; segment "
            f"{segment.name!r} is an input segment of it: implement encode()"
        )

    def reencode(self, segment: Segment, raws: Sequence[Any]) -> list[list[Content]] | None:
        """Every block so far [block][item] from the raw stream, or None: the per-block contents
        of ``encode`` stay valid (stateless encoders). The re-prefill baseline calls it."""
        return None

    # ---- output side --------------------------------------------------------------------------
    def allowed_ids(self, segment: Segment) -> torch.Tensor | None:
        """Expert ids generation may choose in ``segment`` (None: any)."""
        return None

    def stop_markers(self, segment: Segment) -> tuple[str, ...]:
        """Markers (special token names) that end the content early (``<|silence|>``)."""
        return ()

    def max_new_ids(self, segment: Segment, default: int) -> int:
        """Most ids generated in one block (the token budget; ``default`` for frame budgets)."""
        if segment.budget is not None and segment.unit != "frames":
            return int(segment.budget)
        return int(default)

    def fill_ids(self, segment: Segment) -> list[int] | None:
        """Ids that stand in for the segment's fill value (``fill="dummy_action"``)."""
        return None

    def decode(self, segment: Segment, ids: Sequence[int]) -> Decoded:
        """Content ids of one output block -> ``Decoded`` (never raises; problems are named)."""
        return Decoded(list(ids), problems=[f"{segment.name}: {self.spec.name} decodes nothing"])

    def describe(self) -> str:
        """One line for ``sa-moe describe``."""
        return repr(self.pipeline)

    # ---- recorded episodes: training targets, the tokenized cache ---------------------------
    def recorded_source(self, segment: Segment, cameras: Mapping[str, str]) -> StreamSource | None:
        """Where ``segment``'s stream is in a recorded episode whose camera roles map to
        observation keys ``cameras`` (``RecordedEpisode.cameras``, e.g. ``{"front":
        "observation.images.image"}``); default ``source(segment)``. A camera modality reads the
        key of its segment's role here."""
        return self.source(segment)

    def target_source(self, segment: Segment) -> StreamSource | None:
        """Where an output segment's training targets are recorded (None: none; it holds its fill).

        ``StreamSource(ANSWERS)``: the episode's timed answers; ``target`` gets each answer's text
        and the loader spreads the ids over blocks by the segment's budget (``text_blocks``).
        ``StreamSource(ACTIONS or an observation key, series=True)``: one reading per control
        step; each block's steps are grouped into ``segment.budget`` frames, ``resample`` makes
        them one chunk ``[budget, D]`` and ``target`` gets that chunk.
        """
        return None

    def resample(self, segment: Segment, groups: Sequence[np.ndarray]) -> np.ndarray:
        """One block's control steps -> its frames ``[len(groups), D]``.

        groups: per frame, the readings ``[n_steps, D]`` of the control steps it covers (empty
        past the end of the recording). Default: the mean of each group (an empty one repeats the
        previous frame, zeros for the first).
        """
        frames: list[np.ndarray] = []
        width = next((g.shape[1:] for g in groups if len(g)), None)
        for g in groups:
            if len(g):
                frames.append(np.asarray(g, dtype=np.float64).mean(0))
            elif frames:
                frames.append(frames[-1])
            else:
                frames.append(np.zeros(width or (0,), dtype=np.float64))
        return np.stack(frames)

    def target(self, segment: Segment, raw: Any) -> list[int | str]:
        """Label ids (the expert's vocabulary; markers by name) of one raw target of ``segment``:
        an answer's text, or one block's chunk ``[budget, D]`` (see ``target_source``).

        Default: ``from_frozen(segment, frozen(segment, [raw])[0])``.
        """
        parts = self.frozen(segment, [raw])
        if parts is None:
            raise ModalityError(
                f"modality {self.spec.name!r} ({type(self).__name__}) gives no training targets "
                f"for output segment {segment.name!r}: implement target() (or frozen() and "
                "from_frozen())"
            )
        return list(self.from_frozen(segment, parts[0], block=0))  # type: ignore[arg-type]

    def cache_fingerprint(self, segment: Segment) -> dict[str, str]:
        """part name -> SHA-256 (``fingerprint``) of each frozen part ``frozen`` runs for
        ``segment`` (its tokenizer's serialised state, a frozen encoder's weights, the settings
        its output depends on); {} = nothing to cache. A cache built with other values is refused."""
        return {}

    def frozen(self, segment: Segment, raws: Sequence[Any]) -> list[Frozen] | None:
        """What the frozen parts make of every raw value of one stream, in order (None: this
        modality has no frozen parts to cache).

        raws: an input segment's blocks of one stream (no batch dimension: ``[samples]``,
        ``[H, W, 3]``), from block 0 on (a streaming modality runs them as one stream, leaving the
        live streaming state as it was); or an output segment's raw targets (answers' texts,
        block chunks). Returns plain arrays in the tokenizers' own id spaces.
        """
        return None

    def from_frozen(self, segment: Segment, parts: Frozen, *, block: int) -> Content:
        """The rest of ``encode`` (or ``target``) from one ``frozen`` value of one item: content
        ids or ``[n, hidden]`` embeddings (label ids for an output). Streaming modalities are fed
        in block order after ``reset(1)``; trainable parts (an adapter) run with autograd as the
        caller sets it."""
        raise ModalityError(
            f"modality {self.spec.name!r} ({type(self).__name__}) has no frozen parts for "
            f"segment {segment.name!r}: implement from_frozen() together with frozen()"
        )
