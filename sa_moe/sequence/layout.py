"""The time-block layout as data: what one block of the interleaved full-duplex stream holds.

A block (1 s or 0.48 s of the interaction) is a fixed sequence of segments, each wrapped in its
boundary tokens; in ELLSA's 1 s layout::

    <bos>{5 speech embeddings}<eos> <boi>{front image}<eoi> <boi>{wrist image}<eoi>
    <bot>{up to 8 text ids | <silence>}<eot> <boa>{FAST ids of 10 action frames}<eoa>

An optional system prompt ``<bop>...<eop>`` starts the stream. Each segment names an expert
*role* (``speech``, ``vision``, ``text``, ``action``); an expert *variant* maps roles to the
experts of one model (ELLSA's two: speech+text -> ``speech``, vision+action -> ``action``). Boundary
and marker tokens of a segment are processed by that segment's expert. Everything here is plain
data: ``TimeBlockLayout.from_config`` builds it from a dict / OmegaConf node, ``to_config`` writes
it back.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from sa_moe.errors import SaMoeError
from sa_moe.sequence import tokens as tk
from sa_moe.sequence.modality import PRESET_SPECS, PROMPT, ModalitySpec
from sa_moe.sequence.tokens import SpecialTokenIds, SupportsSpecialTokens

MODES: tuple[str, ...] = ("default", "speech_only")
IO = Literal["input", "output"]
FILLS: tuple[str | None, ...] = ("empty", "silence", "dummy_action", None)
ROLES: tuple[str, ...] = ("speech", "vision", "text", "action")

#: The paper's dummy action: no motion, gripper open (LIBERO convention), before normalisation.
DUMMY_ACTION: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0)

#: System prompts of the released code (FACTS.md "ELLSA as released"); tokenise with the text
#: expert's tokenizer and pass the ids as ``EpisodeTimeline.prompt_ids``.
SYSTEM_PROMPTS: dict[str, str] = {
    "default": "Please answer by action or text following the speech instruction.",
    "asr": "Generate a transcript of the speech.",
    "qa": "Please answer the question.",
    "vqa": "Please answer the question based on the image.",
}

#: Expert variants: role -> expert name, and the expert order (= the index each expert has in
#: ``SAMoE(experts)``). "two" is ELLSA; "sva"/"sta" are the paper's 3-expert ablations.
EXPERT_VARIANTS: dict[str, tuple[dict[str, str], tuple[str, ...]]] = {
    "two": (
        {"speech": "speech", "text": "speech", "vision": "action", "action": "action"},
        ("speech", "action"),
    ),
    "sva": (
        {"speech": "speech", "text": "speech", "vision": "vision", "action": "action"},
        ("speech", "vision", "action"),
    ),
    "sta": (
        {"speech": "speech", "text": "text", "vision": "action", "action": "action"},
        ("speech", "text", "action"),
    ),
    "four": (
        {"speech": "speech", "text": "text", "vision": "vision", "action": "action"},
        ("speech", "vision", "text", "action"),
    ),
    "dense": ({r: "dense" for r in ROLES}, ("dense",)),
}

PROMPT_SEGMENT = "prompt"


class LayoutError(SaMoeError, ValueError):
    """An inconsistent layout or a config that does not describe one."""


@dataclass(frozen=True)
class Segment:
    """One segment of a time block (or the system prompt).

    name: unique within the layout (``"image_front"``); the key of timelines and spans.
    modality: ``"speech"``, ``"image"``, ``"text"``, ``"action"`` or a plugin's modality.
    role: the expert role the preset assigns (``"speech"``, ``"vision"``, ``"text"``,
        ``"action"``); variants map roles to experts.
    expert: the expert that processes the segment, its boundary and its marker tokens.
    io: ``"input"`` (never a loss target) or ``"output"`` (content ids and the end token are
        targets; the start token is forced, never predicted).
    content: ``"ids"`` or ``"embeddings"`` (precomputed vectors, e.g. speech encoder output).
    start_token, end_token: boundary tokens (internal names, see ``sa_moe.sequence.tokens``).
    budget: most content items per block, counted in ``unit`` (None = no limit). For
        ``unit="frames"`` (actions) it is the chunk length the ids decode to, not an id count.
    unit: ``"embeddings"``, ``"tokens"`` or ``"frames"``.
    history: blocks of this segment kept in context, counting the block being built (None = all).
        ``history=2`` keeps the previous block's and the current block's rows; see
        ``sa_moe.sequence.history`` for the exact rule.
    fill: what stands in when a block has no content: ``"empty"`` (just the boundary tokens),
        ``"silence"`` (``<|silence|>``), ``"dummy_action"`` (the FAST ids of ``fill_value``,
        supplied to the builder), or None (content required).
    fill_value: the raw dummy action for ``fill="dummy_action"``.
    active_in: modes in which the segment carries content; in other modes it always holds its
        fill (speech-only mode: empty images, dummy actions).
    id_offset: added to the content ids a timeline gives (raw VQ codes -> the expert's ids).
    markers: extra special tokens used inside the segment (``<|silence|>``).
    """

    name: str
    modality: str
    role: str
    expert: str
    io: IO
    content: Literal["ids", "embeddings"]
    start_token: str
    end_token: str
    budget: int | None
    unit: str
    history: int | None = None
    fill: str | None = "empty"
    fill_value: tuple[float, ...] | None = None
    active_in: tuple[str, ...] = MODES
    id_offset: int = 0
    markers: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        where = f"segment {self.name!r}"
        if self.io not in ("input", "output"):
            raise LayoutError(f"{where}: io must be 'input' or 'output', got {self.io!r}")
        if self.content not in ("ids", "embeddings"):
            raise LayoutError(
                f"{where}: content must be 'ids' or 'embeddings', got {self.content!r}"
            )
        if self.io == "output" and self.content != "ids":
            raise LayoutError(
                f"{where}: an output segment must hold token ids (the model predicts them), "
                f"not {self.content!r}"
            )
        if self.budget is not None and self.budget < 0:
            raise LayoutError(f"{where}: budget must be >= 0 or None, got {self.budget}")
        if self.history is not None and self.history < 1:
            raise LayoutError(
                f"{where}: history must be >= 1 (the block being built is always kept) or None "
                f"(keep all), got {self.history}"
            )
        if self.fill not in FILLS:
            raise LayoutError(f"{where}: fill must be one of {FILLS}, got {self.fill!r}")
        if self.fill == "dummy_action" and not self.fill_value:
            raise LayoutError(
                f"{where}: fill 'dummy_action' needs fill_value (e.g. {DUMMY_ACTION})"
            )
        if self.fill == "silence" and tk.SILENCE not in self.markers:
            raise LayoutError(f"{where}: fill 'silence' needs {tk.SILENCE!r} among its markers")
        bad = [m for m in self.active_in if m not in MODES]
        if bad:
            raise LayoutError(f"{where}: unknown mode(s) {bad} in active_in; modes are {MODES}")
        if self.start_token == self.end_token:
            raise LayoutError(f"{where}: start and end token are both {self.start_token!r}")
        if not self.expert:
            raise LayoutError(f"{where}: no expert named")

    @property
    def special_tokens(self) -> tuple[str, ...]:
        """Boundary tokens then markers."""
        return (self.start_token, self.end_token, *self.markers)

    @property
    def is_output(self) -> bool:
        """True for segments the model generates (loss targets)."""
        return self.io == "output"

    @classmethod
    def of(
        cls,
        name: str,
        modality: str,
        io: IO,
        budget: int | None,
        *,
        spec: ModalitySpec | None = None,
        **overrides: Any,
    ) -> Segment:
        """A segment with the defaults of its modality's spec (boundary tokens, content, role).

        spec: the modality's ``ModalitySpec`` (``sa_moe.build`` passes the registered one); None
        takes ELLSA's four first-party specs (``PRESET_SPECS``), which the presets use. Overrides
        of the spec's boundary tokens, content, unit or markers must agree with it.
        """
        spec = spec if spec is not None else PRESET_SPECS.get(modality)
        if spec is None:
            raise LayoutError(
                f"segment {name!r}: modality {modality!r} has no spec here (known without the "
                f"registry: {sorted(PRESET_SPECS)}); build the layout through sa_moe.build (it "
                "resolves registered modalities, `sa-moe plugins --kind modality` lists them) or "
                "pass spec=ModalitySpec(...)"
            )
        if spec.name != modality:
            raise LayoutError(
                f"segment {name!r}: modality {modality!r} was given the spec of {spec.name!r}"
            )
        spec_fields = {
            "content": spec.content,
            "start_token": spec.start_token,
            "end_token": spec.end_token,
            "markers": tuple(spec.markers),
            "unit": spec.unit,
        }
        for key, want in spec_fields.items():
            if key in overrides:
                got = overrides[key]
                got = tuple(got) if isinstance(got, list | tuple) else got
                if got != want:
                    raise LayoutError(
                        f"segment {name!r}: {key}={got!r} disagrees with modality {modality!r}'s "
                        f"spec ({want!r}); drop {key!r} from the segment (the spec supplies it) "
                        "or change the modality"
                    )
        role = overrides.pop("role", spec.role or modality)
        fields = {**spec_fields, "role": role, "expert": overrides.pop("expert", role)}
        fields.update(overrides)
        for key in ("fill_value", "active_in", "markers"):
            if fields.get(key) is not None:
                fields[key] = tuple(fields[key])
        return cls(name=name, modality=modality, io=io, budget=budget, **fields)


@dataclass(frozen=True)
class TimeBlockLayout:
    """Block duration, the ordered segments of one block, the optional prompt, mode and experts.

    experts: expert names in model order (index i = ``SAMoE(experts)[i]``); every segment's
    expert must be listed. ``expert_index(name)`` gives the route id the builder writes.
    Segment tags (the ints stored in ``segment_ids`` and in cache metadata): 0 is the prompt,
    ``1 + i`` is ``segments[i]``.
    """

    block_seconds: float
    segments: tuple[Segment, ...]
    prompt: Segment | None = None
    mode: str = "default"
    experts: tuple[str, ...] = ()
    name: str = ""
    _by_name: dict[str, Segment] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "segments", tuple(self.segments))
        if not self.block_seconds > 0:
            raise LayoutError(
                f"layout {self.name!r}: block_seconds must be > 0, got {self.block_seconds}"
            )
        if not self.segments:
            raise LayoutError(f"layout {self.name!r}: a block needs at least one segment")
        if self.mode not in MODES:
            raise LayoutError(
                f"layout {self.name!r}: mode must be one of {MODES}, got {self.mode!r}"
            )
        by_name: dict[str, Segment] = {}
        for seg in self.all_segments:
            if seg.name in by_name:
                raise LayoutError(f"layout {self.name!r}: two segments are named {seg.name!r}")
            by_name[seg.name] = seg
        if self.prompt is not None and self.prompt.name != PROMPT_SEGMENT:
            raise LayoutError(
                f"the prompt segment must be named {PROMPT_SEGMENT!r}, got {self.prompt.name!r}"
            )
        if PROMPT_SEGMENT in {s.name for s in self.segments}:
            raise LayoutError(f"{PROMPT_SEGMENT!r} is reserved for the system prompt segment")
        object.__setattr__(self, "_by_name", by_name)
        used = list(dict.fromkeys(s.expert for s in (*self.segments, *self._prompt_list)))
        if not self.experts:
            object.__setattr__(self, "experts", tuple(used))
        else:
            object.__setattr__(self, "experts", tuple(self.experts))
            missing = [e for e in used if e not in self.experts]
            if missing:
                raise LayoutError(
                    f"layout {self.name!r}: segments name expert(s) {missing} that are not in "
                    f"experts={list(self.experts)}; add them or remap with with_experts()"
                )
            if len(set(self.experts)) != len(self.experts):
                raise LayoutError(
                    f"layout {self.name!r}: experts {list(self.experts)} repeat a name"
                )

    # -- lookup -------------------------------------------------------------------------------
    @property
    def _prompt_list(self) -> tuple[Segment, ...]:
        return (self.prompt,) if self.prompt is not None else ()

    @property
    def all_segments(self) -> tuple[Segment, ...]:
        """The prompt (if any) then the block segments."""
        return (*self._prompt_list, *self.segments)

    def segment(self, name: str) -> Segment:
        """The segment called ``name`` (LayoutError lists the names)."""
        try:
            return self._by_name[name]
        except KeyError:
            raise LayoutError(
                f"layout {self.name!r} has no segment {name!r} (it has {list(self._by_name)})"
            ) from None

    def tag(self, name: str) -> int:
        """Integer tag of a segment: 0 = prompt, 1 + i = ``segments[i]``."""
        if name == PROMPT_SEGMENT:
            return 0
        for i, seg in enumerate(self.segments):
            if seg.name == name:
                return 1 + i
        self.segment(name)  # raises with the list of names
        raise AssertionError  # pragma: no cover

    def segment_for_tag(self, tag: int) -> Segment | None:
        """Inverse of ``tag`` (None for 0 when there is no prompt, or an unknown tag)."""
        if tag == 0:
            return self.prompt
        return self.segments[tag - 1] if 1 <= tag <= len(self.segments) else None

    @property
    def num_tags(self) -> int:
        """Number of segment tags (prompt slot included)."""
        return 1 + len(self.segments)

    def expert_index(self, expert: str) -> int:
        """Route id of an expert name (its index in ``experts``)."""
        try:
            return self.experts.index(expert)
        except ValueError:
            raise LayoutError(
                f"layout {self.name!r} has no expert {expert!r} (experts: {list(self.experts)})"
            ) from None

    def is_active(self, segment: Segment) -> bool:
        """Whether ``segment`` carries content in this layout's mode (else it holds its fill)."""
        return self.mode in segment.active_in

    @property
    def output_segments(self) -> tuple[Segment, ...]:
        """Block segments the model generates, in block order."""
        return tuple(s for s in self.segments if s.is_output)

    # -- special tokens -----------------------------------------------------------------------
    def special_tokens_for(self, expert: str) -> list[str]:
        """Special tokens processed by ``expert``: boundary and marker tokens of its segments."""
        self.expert_index(expert)
        out: dict[str, None] = {}
        for seg in self.all_segments:
            if seg.expert == expert:
                out.update(dict.fromkeys(seg.special_tokens))
        return list(out)

    def attach(
        self, experts: Mapping[str, SupportsSpecialTokens] | Sequence[Any]
    ) -> SpecialTokenIds:
        """Add each expert's special tokens through its ``add_special_tokens`` and record the ids.

        experts: ``{expert_name: expert}`` or a sequence of objects with ``.name`` (e.g.
        ``sa_moe.model.Expert``). Every expert of the layout must be given.
        """
        if not isinstance(experts, Mapping):
            experts = {getattr(e, "name", None): e for e in experts}
        missing = [e for e in self.experts if e not in experts]
        if missing:
            raise LayoutError(
                f"attach: layout {self.name!r} routes segments to expert(s) {missing} but only "
                f"{sorted(str(k) for k in experts)} were given"
            )
        table: dict[str, dict[str, int]] = {}
        for name in self.experts:
            tokens = self.special_tokens_for(name)
            ids = experts[name].add_special_tokens(tokens)
            lost = [t for t in tokens if t not in ids]
            if lost:
                raise LayoutError(f"attach: expert {name!r} returned no id for {lost}")
            table[name] = {t: int(ids[t]) for t in tokens}
        return SpecialTokenIds(table)

    # -- variants -----------------------------------------------------------------------------
    def with_experts(
        self, mapping: Mapping[str, str], order: Sequence[str] | None = None
    ) -> TimeBlockLayout:
        """A copy whose segments are routed by ``mapping``.

        mapping keys are segment names (``"image_wrist"``) or roles (``"vision"``); a segment
        name wins over its role. Segments matched by neither keep their expert. order: the expert
        order (route ids); default: first appearance over the block segments, then the prompt.
        """
        known = set(self._by_name) | {s.role for s in self.all_segments}
        unknown = [k for k in mapping if k not in known]
        if unknown:
            raise LayoutError(
                f"with_experts: {unknown} name neither a segment ({list(self._by_name)}) nor a "
                f"role ({sorted({s.role for s in self.all_segments})})"
            )

        def route(seg: Segment) -> Segment:
            expert = mapping.get(seg.name, mapping.get(seg.role, seg.expert))
            return replace(seg, expert=expert)

        segments = tuple(route(s) for s in self.segments)
        prompt = route(self.prompt) if self.prompt is not None else None
        if order is None:
            order = list(
                dict.fromkeys(s.expert for s in (*segments, *((prompt,) if prompt else ())))
            )
        return replace(self, segments=segments, prompt=prompt, experts=tuple(order))

    def with_variant(self, variant: str) -> TimeBlockLayout:
        """Route by a named variant of ``EXPERT_VARIANTS`` (two, sva, sta, four, dense)."""
        if variant not in EXPERT_VARIANTS:
            raise LayoutError(
                f"unknown expert variant {variant!r}; choose one of {sorted(EXPERT_VARIANTS)} or "
                "call with_experts({role_or_segment: expert})"
            )
        mapping, order = EXPERT_VARIANTS[variant]
        roles = {s.role for s in self.all_segments}
        return self.with_experts({r: e for r, e in mapping.items() if r in roles}, order)

    def with_mode(self, mode: str) -> TimeBlockLayout:
        """A copy in another mode (``default`` or ``speech_only``), same segments.

        The mode only decides which segments are active (``Segment.active_in``). The presets'
        speech-only block also has other segments (one image slot, no windows), as released:
        build it with ``layout_1s(mode="speech_only")``.
        """
        return replace(self, mode=mode)

    def without_prompt(self) -> TimeBlockLayout:
        """A copy with no system prompt segment."""
        experts = [e for e in self.experts if any(s.expert == e for s in self.segments)]
        return replace(self, prompt=None, experts=tuple(experts))

    # -- config -------------------------------------------------------------------------------
    def to_config(self) -> dict[str, Any]:
        """Plain-dict form; ``TimeBlockLayout.from_config(layout.to_config()) == layout``."""

        def seg(s: Segment) -> dict[str, Any]:
            d = {
                "name": s.name,
                "modality": s.modality,
                "role": s.role,
                "expert": s.expert,
                "io": s.io,
                "content": s.content,
                "start_token": s.start_token,
                "end_token": s.end_token,
                "budget": s.budget,
                "unit": s.unit,
                "history": s.history,
                "fill": s.fill,
                "fill_value": list(s.fill_value) if s.fill_value is not None else None,
                "active_in": list(s.active_in),
                "id_offset": s.id_offset,
                "markers": list(s.markers),
            }
            return d

        return {
            "name": self.name,
            "block_seconds": self.block_seconds,
            "mode": self.mode,
            "experts": list(self.experts),
            "prompt": seg(self.prompt) if self.prompt is not None else None,
            "segments": [seg(s) for s in self.segments],
        }

    @classmethod
    def from_config(
        cls,
        cfg: Mapping[str, Any] | None = None,
        /,
        specs: Callable[[str], ModalitySpec] | Mapping[str, ModalitySpec] | None = None,
        **fields: Any,
    ) -> TimeBlockLayout:
        """Build from a mapping (dict or OmegaConf node) or keyword fields (Hydra ``_target_``).

        Keys: ``block_seconds``, ``segments`` (list of segment mappings: ``name``, ``modality``,
        ``io``, ``budget`` and any Segment field; built-in modalities fill in boundary tokens,
        content and role), ``prompt`` (a segment mapping, ``true`` for the default prompt segment,
        or null), ``mode``, ``experts`` (expert order) or ``variant`` (a name in EXPERT_VARIANTS),
        ``name``. specs: modality name -> ``ModalitySpec`` (a mapping or a function; ``sa_moe.build``
        passes the registry's); None = ``PRESET_SPECS``.
        """
        data = _plain(cfg) if cfg is not None else {}
        data.update(_plain(fields))
        data.pop("_target_", None)
        allowed = {"block_seconds", "segments", "prompt", "mode", "experts", "variant", "name"}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise LayoutError(
                f"layout config: unknown key(s) {unknown}; allowed: {sorted(allowed)}"
            )
        for key in ("block_seconds", "segments"):
            if key not in data:
                raise LayoutError(f"layout config: missing {key!r}")
        segments = tuple(_segment_from_config(d, specs) for d in data["segments"])
        prompt_cfg = data.get("prompt")
        if prompt_cfg is True:
            prompt = prompt_segment()
        elif prompt_cfg in (None, False):
            prompt = None
        else:
            prompt = _segment_from_config({"name": PROMPT_SEGMENT, **prompt_cfg}, specs)
        layout = cls(
            block_seconds=float(data["block_seconds"]),
            segments=segments,
            prompt=prompt,
            mode=data.get("mode", "default"),
            experts=tuple(data.get("experts") or ()),
            name=data.get("name", ""),
        )
        if data.get("variant"):
            layout = layout.with_variant(data["variant"])
        return layout


def _plain(obj: Any) -> Any:
    """OmegaConf containers -> plain dicts/lists (left untouched when omegaconf is absent)."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf
    except ImportError:  # pragma: no cover - omegaconf is a dependency
        return dict(obj) if isinstance(obj, Mapping) else obj
    if isinstance(obj, DictConfig | ListConfig):
        return OmegaConf.to_container(obj, resolve=True)
    if isinstance(obj, Mapping):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    return obj


def _segment_from_config(
    d: Mapping[str, Any],
    specs: Callable[[str], ModalitySpec] | Mapping[str, ModalitySpec] | None = None,
) -> Segment:
    d = dict(_plain(d))
    for key in ("name", "modality", "io"):
        if key not in d:
            raise LayoutError(f"segment config {d}: missing {key!r}")
    name, modality, io = d.pop("name"), d.pop("modality"), d.pop("io")
    budget = d.pop("budget", None)
    allowed = {f for f in Segment.__dataclass_fields__} - {"name", "modality", "io", "budget"}
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise LayoutError(f"segment {name!r}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    if modality == PROMPT.name:
        return prompt_segment(**d)
    if specs is None:
        spec = None
    elif callable(specs):
        spec = specs(modality)
    elif modality in specs:
        spec = specs[modality]
    else:
        raise LayoutError(
            f"segment {name!r}: modality {modality!r} is not registered (modalities: "
            f"{sorted(specs)}); install the plugin that provides it or fix the name"
        )
    return Segment.of(name, modality, io, budget, spec=spec, **d)


# -- presets ------------------------------------------------------------------------------------
def prompt_segment(**overrides: Any) -> Segment:
    """The system prompt segment ``<|prompt_start|> ids <|prompt_end|>``, text role, kept forever."""
    fields: dict[str, Any] = {
        "modality": PROMPT.name,
        "role": PROMPT.role,
        "expert": PROMPT.role,
        "io": "input",
        "content": "ids",
        "start_token": PROMPT.start_token,
        "end_token": PROMPT.end_token,
        "budget": None,
        "unit": "tokens",
        "history": None,
        "fill": "empty",
    }
    fields.update(overrides)
    for key in ("fill_value", "active_in", "markers"):
        if fields.get(key) is not None:
            fields[key] = tuple(fields[key])
    return Segment(name=PROMPT_SEGMENT, **fields)


def ellsa_segments(
    speech: int,
    text: int,
    action_frames: int,
    image_tokens: int | None = 625,
    mode: str = "default",
) -> tuple[Segment, ...]:
    """ELLSA's block as released, per mode.

    default: speech in, front image, wrist image, text out, action out. Speech and text of every
    block are kept; images and actions of the previous and the current block (``history=2``).
    speech_only: speech in, one image slot (``<|image_start|><|image_end|>`` unless a question
    image is given, e.g. context-grounded VQA's first block), text out, dummy action out; the
    released code keeps every block of it (no windows), so a question image stays visible.
    """
    if mode == "default":
        return (
            Segment.of("speech_in", "speech", "input", speech, history=None, fill="empty"),
            Segment.of(
                "image_front", "image", "input", image_tokens, history=2, fill="empty",
                active_in=("default",),
            ),
            Segment.of(
                "image_wrist", "image", "input", image_tokens, history=2, fill="empty",
                active_in=("default",),
            ),
            Segment.of("text_out", "text", "output", text, history=None, fill="silence"),
            Segment.of(
                "action_out", "action", "output", action_frames, history=2, fill="dummy_action",
                fill_value=DUMMY_ACTION, active_in=("default",),
            ),
        )  # fmt: skip
    if mode == "speech_only":
        return (
            Segment.of("speech_in", "speech", "input", speech, history=None, fill="empty"),
            Segment.of("image", "image", "input", image_tokens, history=None, fill="empty"),
            Segment.of("text_out", "text", "output", text, history=None, fill="silence"),
            Segment.of(
                "action_out", "action", "output", action_frames, history=None,
                fill="dummy_action", fill_value=DUMMY_ACTION, active_in=("default",),
            ),
        )  # fmt: skip
    raise LayoutError(f"ellsa_segments: mode must be one of {MODES}, got {mode!r}")


def _preset(
    name: str,
    seconds: float,
    speech: int,
    text: int,
    frames: int,
    mode: str,
    variant: str,
    prompt: bool,
) -> TimeBlockLayout:
    base = TimeBlockLayout(
        block_seconds=seconds,
        segments=ellsa_segments(speech=speech, text=text, action_frames=frames, mode=mode),
        prompt=prompt_segment() if prompt else None,
        mode=mode,
        name=name if mode == "default" else f"{name}_{mode}",
    )
    return base.with_variant(variant)


def layout_1s(mode: str = "default", variant: str = "two", prompt: bool = True) -> TimeBlockLayout:
    """ELLSA's 1 s block: 5 speech embeddings, front + wrist image (625 ids each), up to 8 text
    ids or ``<|silence|>``, 10 action frames (speech_only: one image slot, dummy actions)."""
    return _preset("ellsa_1s", 1.0, 5, 8, 10, mode, variant, prompt)


def layout_048s(
    mode: str = "default", variant: str = "two", prompt: bool = True
) -> TimeBlockLayout:
    """The 0.48 s ablation block: 2 speech embeddings, the images, 4 text ids, 5 action frames."""
    return _preset("ellsa_048s", 0.48, 2, 4, 5, mode, variant, prompt)


PRESETS = {"1s": layout_1s, "0.48s": layout_048s}


def layout_preset(name: str, **kwargs: Any) -> TimeBlockLayout:
    """A preset by name (``"1s"``, ``"0.48s"``)."""
    if name not in PRESETS:
        raise LayoutError(f"unknown layout preset {name!r}; presets: {sorted(PRESETS)}")
    return PRESETS[name](**kwargs)
