"""``build(cfg)``: the one place that turns a composed config into objects.

Everything else in sa-moe receives objects. This module is the only caller of
``hydra.utils.instantiate`` and the only place that resolves registered plugin names.

Config conventions (see ``docs/plugins.md``):

- A node that names a plugin carries ``_plugin_: <registered name>``; its other keys are keyword
  arguments of the registered target. ``_call_: <attr>`` calls an attribute of the target instead
  (``_call_: from_pretrained``). A node with ``_target_`` is passed to ``hydra.utils.instantiate``.
- An LLM expert (``expert/*.yaml``) names a checkpoint ``source``: at ``size=paper`` the local
  directory ``paths.<source>``; at ``size=tiny`` the HF config ``size.models.<source>``. Experts
  naming the same source start from identical weights ("separated experts are initialised from
  the same model"). An expert node with ``_plugin_`` is built by a registered expert builder
  called as ``builder(name, context, **params)`` with an ``ExpertContext``.
- ``_refs_: {param: part.name}`` passes an object built earlier as a parameter, e.g.
  ``_refs_: {encoder: encoders.speech, expert: experts.speech}``. Build order: experts,
  tokenizers, encoders, modalities, layout (with the vocabulary), env.
- ``${expert:NAME,ATTR}`` in a plugin node resolves, during ``build``, to an attribute of a built
  expert, e.g. ``expert_hidden: ${expert:speech,hidden_size}`` for an encoder adapter.
"""

from __future__ import annotations

import contextvars
import copy
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from sa_moe.errors import SaMoeError
from sa_moe.registry import get_plugin_manager

#: sizes: tiny and small build experts from the HF configs in size.models; paper loads paths.*
SIZES = ("tiny", "small", "paper")
PARTS = ("model", "tokenizers", "encoders", "modalities", "layout", "env", "voice")
PLUGIN_KEY, CALL_KEY, REFS_KEY = "_plugin_", "_call_", "_refs_"
_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


class BuildError(SaMoeError, ValueError):
    """A composed config that cannot be turned into objects (names the key and the way out)."""


@dataclass
class ExpertContext:
    """What a registered expert builder gets besides its own parameters.

    size: "tiny", "small" (both built from HF configs) or "paper" (local checkpoints); dtype: the size's parameter dtype; paths: ``cfg.paths`` as a dict;
    experts: the experts built so far, in route order (a builder may match their geometry).
    """

    size: str
    dtype: torch.dtype
    paths: dict[str, Any]
    experts: dict[str, Any]


@dataclass
class System:
    """What ``build`` returns: the model and every part and id mapping the runtime needs.

    experts: name -> ``sa_moe.model.Expert`` in route order (route id = position); token_ids: the
    layout's special tokens per expert; modalities: modality name -> bound
    ``sa_moe.modality.Modality``; fill_ids: segment -> ids of its fill value (the dummy action);
    prompt_ids: task -> system prompt ids (when the layout has a prompt). ``cfg`` is kept for
    records only: nothing downstream reads it.

    layouts: mode -> the layout of that mode when it differs in segments from ``layout`` (ELLSA's
    speech-only block has one image slot where the default block has two cameras). ``build``
    finds it as the config ``layout/<layout name>_<mode>.yaml`` on the config search path and
    routes it like ``layout``; the modalities are bound over the segments of every layout, so one
    ``System`` (one model, one vocabulary) trains and runs both. ``layout_for(mode)`` picks it
    (``layout.with_mode(mode)`` where there is none); ``for_mode(mode)`` is this system seen
    through it: ``DuplexSession(system.for_mode("speech_only"), task="asr")``.
    """

    cfg: DictConfig | None = None
    experts: dict[str, Any] = field(default_factory=dict)
    model: Any = None
    layout: Any = None
    token_ids: Any = None
    tokenizers: dict[str, Any] = field(default_factory=dict)
    encoders: dict[str, Any] = field(default_factory=dict)
    modalities: dict[str, Any] = field(default_factory=dict)
    env: Any = None
    fill_ids: dict[str, list[int]] = field(default_factory=dict)
    prompt_ids: dict[str, list[int]] = field(default_factory=dict)
    voice: Any = None
    speech_output: Any = None
    layouts: dict[str, Any] = field(default_factory=dict)

    def modality(self, segment: Any) -> Any:
        """The bound modality of ``segment`` (a ``Segment`` or the name of one in ``layout`` or a
        mode's layout; None when the config builds none for its kind)."""
        if isinstance(segment, str):
            for layout in (self.layout, *self.layouts.values()):
                if segment in {s.name for s in layout.all_segments}:
                    segment = layout.segment(segment)
                    break
            else:
                segment = self.layout.segment(segment)  # raises, naming the segments
        return self.modalities.get(segment.modality)

    def layout_for(self, mode: str) -> Any:
        """The layout of ``mode`` (``default`` or ``speech_only``): ``layout`` in its own mode, a
        sibling of ``layouts`` when the experiment has one, else ``layout.with_mode(mode)`` (same
        segments, those inactive in ``mode`` hold their fill)."""
        from sa_moe.sequence.layout import MODES, LayoutError

        if mode not in MODES:
            raise LayoutError(f"unknown layout mode {mode!r}; modes are {MODES}")
        if mode == self.layout.mode:
            return self.layout
        if mode in self.layouts:
            return self.layouts[mode]
        return self.layout.with_mode(mode)

    def for_mode(self, mode: str) -> System:
        """The system with ``layout_for(mode)`` as its layout (every part shared, nothing copied):
        what a session or a sequence builder of that mode is built from."""
        layout = self.layout_for(mode)
        if layout is self.layout:
            return self
        from dataclasses import replace

        return replace(self, layout=layout, layouts={self.layout.mode: self.layout, **self.layouts})

    def sequence_builder(self, mode: str | None = None, **kwargs: Any) -> Any:
        """A ``SequenceBuilder`` for this system's layout (or ``layout_for(mode)``), ids and fills."""
        from sa_moe.sequence import SequenceBuilder

        layout = self.layout if mode is None else self.layout_for(mode)
        return SequenceBuilder(layout, self.token_ids, fill_ids=self.fill_ids, **kwargs)

    @classmethod
    def assemble(
        cls,
        experts: Mapping[str, Any] | Sequence[Any],
        layout: Any,
        modalities: Mapping[str, Any] | Sequence[Any] = (),
        *,
        tokenizers: Mapping[str, Any] | None = None,
        encoders: Mapping[str, Any] | None = None,
        env: Any = None,
        cfg: DictConfig | None = None,
        layouts: Mapping[str, Any] | None = None,
    ) -> System:
        """Join built parts: the ``SAMoE``, the vocabulary (``attach_vocabulary``), the env.

        experts: in route order (a mapping or objects with ``.name``); modalities: bound here
        (a mapping by modality name, or instances, keyed by their ``spec.name``); layouts: mode ->
        a layout of that mode with other segments (``System.layouts``), bound with ``layout``.
        """
        from sa_moe.model import SAMoE

        if not isinstance(experts, Mapping):
            experts = {e.name: e for e in experts}
        given = modalities.values() if isinstance(modalities, Mapping) else modalities
        mods = {m.spec.name: m for m in given}
        system = cls(
            cfg=cfg,
            experts=dict(experts),
            layout=layout,
            tokenizers=dict(tokenizers or {}),
            encoders=dict(encoders or {}),
            modalities=mods,
            env=env,
            layouts=dict(layouts or {}),
        )
        for mode, other in system.layouts.items():
            if other.mode != mode or list(other.experts) != list(layout.experts):
                raise BuildError(
                    f"layouts[{mode!r}]: layout {other.name!r} is in mode {other.mode!r} and routes "
                    f"to {list(other.experts)}; it must be in mode {mode!r} and route to the "
                    f"experts of {layout.name!r} ({list(layout.experts)}), in the same order"
                )
        system.model = SAMoE(list(system.experts.values()))
        system.token_ids, system.fill_ids = attach_vocabulary(
            system.experts, layout, mods, others=tuple(system.layouts.values())
        )
        if env is not None:
            for m in mods.values():
                m.bind_env(env)
        if layout.prompt is not None:
            text = next((m for m in mods.values() if hasattr(m, "prompt_ids")), None)
            if text is not None:
                system.prompt_ids = {t: text.prompt_ids(t) for t in text.prompts}
        return system


def attach_vocabulary(
    experts: Mapping[str, Any],
    layout: Any,
    modalities: Mapping[str, Any],
    others: Sequence[Any] = (),
) -> tuple[Any, dict[str, list[int]]]:
    """All vocabulary surgery, in one documented order; returns (token ids, fill ids).

    others: the layouts of other modes (``System.layouts``): their segments are bound with
    ``layout``'s (a segment name means one segment in every mode) and their special tokens added.

    1. each modality's ``prepare``: the shared text tokenizer goes to the text-side experts that
       have none (tiny experts), so a special token gets one id in both;
    2. the layout's special tokens (boundary tokens, markers) are added to each expert
       (``TimeBlockLayout.attach``: existing tokens keep their ids, new rows are appended);
    3. each modality's ``bind``: image ids at ``offset + code``, FAST ids at ``last_id - f``, the
       dummy action's ids, the allowed-id sets;
    4. the ranges of every expert are proven disjoint and inside its vocabulary (text, special,
       image, FAST, a plugin's), or ``BuildError`` names the overlapping ranges.
    """
    from sa_moe.modality import BindContext

    segments = {s.name: s for s in layout.all_segments}
    for other in others:
        for s in other.all_segments:
            segments.setdefault(s.name, s)
    by_modality: dict[str, list[Any]] = {}
    for seg in segments.values():
        by_modality.setdefault(seg.modality, []).append(seg)
    contexts = {
        name: BindContext(layout, tuple(by_modality.get(m.spec.name, ())), experts)
        for name, m in modalities.items()
    }
    for name, m in modalities.items():
        m.prepare(contexts[name])
    token_ids = layout.attach(experts)
    if others:  # tokens already added keep their ids; a mode's own tokens join the table
        from sa_moe.sequence.tokens import SpecialTokenIds

        table = {e: dict(token_ids.ids(e)) for e in token_ids.experts}
        for other in others:
            for e, ids in other.attach(experts).by_expert.items():
                table.setdefault(e, {}).update(ids)
        token_ids = SpecialTokenIds(table)
    for name, m in modalities.items():
        contexts[name].token_ids = token_ids
        m.bind(contexts[name])
    ranges: dict[str, list[tuple[int, int, str]]] = {e: [] for e in experts}
    for expert in layout.experts:
        for tok, i in token_ids.ids(expert).items():
            ranges[expert].append((i, i, f"special {tok}"))
    for name, m in modalities.items():
        for expert, rs in m.id_ranges().items():
            if expert not in ranges:
                raise BuildError(
                    f"modality {name!r} reports ids of expert {expert!r}, which the model does not "
                    f"have (experts: {list(experts)})"
                )
            # one modality may report a range once per segment; two modalities never share one
            ranges[expert].extend(
                dict.fromkeys((lo, hi, f"{what} ({name})") for lo, hi, what in rs)
            )
    for expert, rs in ranges.items():
        vocab = experts[expert].vocab_size
        for lo, hi, what in rs:
            if lo < 0 or hi >= vocab:
                raise BuildError(
                    f"expert {expert!r}: {what} ids [{lo}, {hi}] fall outside its vocabulary of "
                    f"{vocab}; move the range (vocab.image_offset / vocab.fast_last_id) or grow "
                    "the expert's vocab_size"
                )
        rs = sorted(rs)
        for (lo1, hi1, w1), (lo2, hi2, w2) in zip(rs, rs[1:]):
            if lo2 <= hi1:
                raise BuildError(
                    f"expert {expert!r}: {w1} ids [{lo1}, {hi1}] overlap {w2} ids [{lo2}, {hi2}]; "
                    "each id means one thing: move one of the ranges (for the first-party "
                    "modalities vocab.image_offset / vocab.fast_last_id) or grow the expert's "
                    "vocab_size"
                )
    fill_ids: dict[str, list[int]] = {}
    for seg in segments.values():
        if seg.fill == "dummy_action":
            m = modalities.get(seg.modality)
            ids = m.fill_ids(seg) if m is not None else None
            if ids is not None:
                fill_ids[seg.name] = list(ids)
    return token_ids, fill_ids


# ---------------------------------------------------------------------------- ${expert:...}
_BUILDING: contextvars.ContextVar[dict[str, Any] | None] = contextvars.ContextVar(
    "sa_moe_building_experts", default=None
)


def _expert_resolver(name: str, attr: str = "hidden_size") -> Any:
    experts = _BUILDING.get()
    if experts is None:
        raise BuildError(
            f"${{expert:{name},{attr}}} is resolved only inside sa_moe.build.build(), after the "
            "experts are built; read the config through build(cfg) instead"
        )
    if name not in experts:
        raise BuildError(
            f"${{expert:{name},{attr}}}: no expert {name!r}; the model has {list(experts)}"
        )
    return getattr(experts[name], attr)


OmegaConf.register_new_resolver("expert", _expert_resolver, replace=True)


# ---------------------------------------------------------------------------- plugins
def instantiate_plugin(
    kind: str, node: Any, where: str, built: System | None = None, **extra: Any
) -> Any:
    """Build one plugin node: ``{_plugin_: name, [_call_: attr], [_refs_: {...}], **params}``.

    A node with ``_target_`` goes to ``hydra.utils.instantiate``. ``extra`` keyword arguments
    are passed along with the node's parameters; ``_refs_`` are looked up in ``built``.
    """
    if isinstance(node, DictConfig) and "_target_" in node:
        from hydra.utils import instantiate

        return instantiate(node, **extra)
    params = _plain(node)
    if not isinstance(params, dict) or PLUGIN_KEY not in params:
        raise BuildError(
            f"{where}: expected a plugin node with '{PLUGIN_KEY}: <registered {kind} name>', got "
            f"{params!r}; `sa-moe plugins` lists the registered {kind}s"
        )
    for param, value in params.items():  # nested {_target_: ...} values: plain data objects
        if isinstance(value, dict) and "_target_" in value:
            from hydra.utils import instantiate

            params[param] = instantiate(value)
    for param, ref in (params.pop(REFS_KEY, None) or {}).items():
        params[param] = _resolve_ref(built, str(ref), f"{where}.{REFS_KEY}.{param}")
    name = params.pop(PLUGIN_KEY)
    call = params.pop(CALL_KEY, None)
    params.pop("description", None)
    target = get_plugin_manager().lookup(kind, str(name))
    if call is not None:
        if not hasattr(target, call):
            raise BuildError(
                f"{where}: {kind} {name!r} ({target!r}) has no attribute {call!r} (from "
                f"'{CALL_KEY}'); remove '{CALL_KEY}' or name one of its constructors"
            )
        target = getattr(target, call)
    if not callable(target):
        if params or extra:
            raise BuildError(
                f"{where}: {kind} {name!r} is a {type(target).__name__} object, not a callable; "
                f"it takes no parameters (got {sorted({**params, **extra})})"
            )
        return target
    try:
        return target(**params, **extra)
    except TypeError as exc:
        raise BuildError(
            f"{where}: {kind} {name!r} could not be built with parameters "
            f"{sorted({**params, **extra})}: {exc}"
        ) from exc


def _resolve_ref(built: System | None, ref: str, where: str) -> Any:
    part, _, name = ref.partition(".")
    groups = ("experts", "tokenizers", "encoders", "modalities")
    if built is not None and part in ("layout", "model", "token_ids") and not name:
        obj = getattr(built, part)
        if obj is not None:
            return obj
    elif built is not None and part in groups and name in getattr(built, part):
        return getattr(built, part)[name]
    have = [] if built is None else [f"{g}.{n}" for g in groups for n in getattr(built, g)]
    raise BuildError(
        f"{where}: {ref!r} is not built (yet); refs name an object built earlier: "
        f"{', '.join(have) or 'nothing built'} (order: experts, tokenizers, encoders, "
        "modalities, layout, env)"
    )


def _plain(node: Any) -> Any:
    if isinstance(node, DictConfig) or OmegaConf.is_config(node):
        return OmegaConf.to_container(node, resolve=True)
    return copy.deepcopy(node)


# ---------------------------------------------------------------------------- experts
def _size(cfg: DictConfig) -> tuple[str, torch.dtype]:
    name = str(cfg.size.name)
    if name not in SIZES:
        raise BuildError(f"size.name must be one of {', '.join(SIZES)}, got {name!r}")
    dtype = str(cfg.size.get("dtype", "float32"))
    if dtype not in _DTYPES:
        raise BuildError(f"size.dtype {dtype!r} is not one of {sorted(_DTYPES)}")
    return name, _DTYPES[dtype]


def _source_expert(cfg: DictConfig, name: str, node: DictConfig, size: str, dtype: torch.dtype):
    from transformers import AutoConfig

    from sa_moe.model import Expert

    source = node.get("source")
    if not source:
        raise BuildError(
            f"experts.{name}: an LLM expert needs 'source: <checkpoint key>' (or '{PLUGIN_KEY}')"
        )
    what = node.get("description") or source
    if size == "paper":
        path = cfg.paths.get(source)
        if path is None:
            raise BuildError(
                f"experiment {cfg.get('name')!r} at size=paper: expert {name!r} loads "
                f"paths.{source} ({what}), which is not set; pass paths.{source}=/local/checkpoint "
                "(a save_pretrained directory; nothing is downloaded), or use size=tiny"
            )
        p = Path(str(path)).expanduser()
        if not (p / "config.json").is_file():
            state = "does not exist" if not p.exists() else "has no config.json"
            raise BuildError(
                f"expert {name!r}: paths.{source}={str(path)!r} {state}; it must be a local "
                f"save_pretrained directory of {what}"
            )
        return Expert.from_pretrained(name, p, dtype=dtype)
    models = cfg.size.get("models") or {}
    if source not in models:
        raise BuildError(
            f"expert {name!r}: size={size} has no HF config for source {source!r} "
            f"(size.models has {sorted(models)}); add size.models.{source}"
        )
    hf = _plain(models[source])
    seed = hf.pop("seed", 0)
    model_type = hf.pop("model_type")
    return Expert.from_config(name, AutoConfig.for_model(model_type, **hf), seed=seed).to(dtype)


def build_experts(cfg: DictConfig) -> dict[str, Any]:
    """The experts of ``cfg.model.experts`` (route order), each from ``cfg.experts[name]``."""
    from sa_moe.model import Expert

    order = [str(e) for e in cfg.model.experts]
    defined = list(cfg.get("experts") or {})
    if not order:
        raise BuildError(
            "model.experts is empty: no experiment selected? pass experiment=<name> "
            f"(e.g. experiment=ellsa); experts defined: {defined}"
        )
    missing = [e for e in order if e not in defined]
    unused = [e for e in defined if e not in order]
    if missing or unused or len(set(order)) != len(order):
        raise BuildError(
            f"model.experts={order} must list each expert of experts ({defined}) exactly once "
            f"(missing config: {missing}, not routed: {unused})"
        )
    size, dtype = _size(cfg)
    if size == "paper":  # every missing checkpoint in one error, before loading gigabytes
        unset = sorted(
            {
                str(cfg.experts[n].source)
                for n in order
                if PLUGIN_KEY not in cfg.experts[n]
                and cfg.experts[n].get("source")
                and cfg.paths.get(cfg.experts[n].source) is None
            }
        )
        if len(unset) > 1:
            raise BuildError(
                f"experiment {cfg.get('name')!r} at size=paper loads local checkpoints that are "
                f"not set: {', '.join(f'paths.{u}' for u in unset)}; pass each as "
                f"paths.<key>=/local/save_pretrained/dir (nothing is downloaded), or use size=tiny"
            )
    built: dict[str, Any] = {}
    by_source: dict[str, Any] = {}
    for name in order:
        node = cfg.experts[name]
        if PLUGIN_KEY in node:
            ctx = ExpertContext(size, dtype, dict(_plain(cfg.paths)), dict(built))
            expert = instantiate_plugin(
                "expert", node, f"experts.{name}", None, name=name, context=ctx
            )
            if not isinstance(expert, Expert):
                raise BuildError(
                    f"experts.{name}: expert builder {node[PLUGIN_KEY]!r} returned "
                    f"{type(expert).__name__}, not a sa_moe.model.Expert"
                )
        elif node.source in by_source:  # same model: identical initial weights, own copy
            first = by_source[node.source]
            expert = Expert(name, copy.deepcopy(first.hf_model), copy.deepcopy(first.tokenizer))
        else:
            expert = _source_expert(cfg, name, node, size, dtype)
            by_source[node.source] = expert
        built[name] = expert
    return built


# ---------------------------------------------------------------------------- the rest
def _registered_spec(name: str) -> Any:
    """The ``ModalitySpec`` of the registered modality ``name``."""
    target = get_plugin_manager().lookup("modality", name)
    spec = getattr(target, "spec", None)
    if spec is None:
        raise BuildError(
            f"modality {name!r} ({target!r}) has no `spec` (a ModalitySpec); a modality plugin is a "
            "sa_moe.modality.Modality subclass with a class attribute spec = ModalitySpec(...)"
        )
    return spec


def build_layout(cfg: DictConfig, experts: Collection[str]) -> Any:
    """The ``TimeBlockLayout`` of ``cfg.layout`` (modalities resolved through the registry) whose
    expert order must equal ``experts``."""
    from sa_moe.sequence.layout import TimeBlockLayout

    node = cfg.layout
    if isinstance(node, DictConfig) and "_target_" in node:
        from hydra.utils import instantiate

        layout = instantiate(node)
    else:
        layout = TimeBlockLayout.from_config(node, specs=_registered_spec)
    if list(layout.experts) != list(experts):
        raise BuildError(
            f"layout {layout.name!r} routes to experts {list(layout.experts)} but "
            f"model.experts is {list(experts)}; set layout.variant (two | sva | sta | dense) or "
            "layout.experts to match the experiment's experts, in the same order"
        )
    return layout


def _config_file(relative: str) -> Path | None:
    """The first ``relative`` config file on the search path: sa-moe's ``conf/``, then every
    plugin's ``sa_moe_config_searchpath`` directory (``pkg://`` or ``file://``)."""
    import importlib.resources

    from sa_moe.conf import CONF_DIR

    roots: list[Any] = [CONF_DIR]
    for entry in get_plugin_manager().config_searchpath():
        kind, _, where = entry.path.partition("://")
        try:
            roots.append(importlib.resources.files(where) if kind == "pkg" else Path(where))
        except (ImportError, TypeError, ValueError):  # a broken plugin is reported elsewhere
            continue
    for root in roots:
        candidate = root.joinpath(*relative.split("/"))
        if candidate.is_file():
            return Path(str(candidate))
    return None


def mode_layouts(layout: Any) -> dict[str, Any]:
    """The layouts of ``layout``'s other modes: ``layout/<name>_<mode>.yaml`` where the search
    path has one (``ellsa_1s_speech_only``), routed like ``layout`` (a segment keeps the expert of
    ``layout``'s segment of that name, else of its role) and with ``layout``'s prompt."""
    from dataclasses import replace

    from sa_moe.sequence.layout import MODES, TimeBlockLayout

    out: dict[str, Any] = {}
    for mode in MODES:
        path = _config_file(f"layout/{layout.name}_{mode}.yaml") if mode != layout.mode else None
        if path is None:
            continue
        other = TimeBlockLayout.from_config(OmegaConf.load(path), specs=_registered_spec)
        where = f"layout {other.name!r} ({path})"
        if other.mode != mode:
            raise BuildError(
                f"{where} is the {mode} layout of {layout.name!r} by its name but is in mode "
                f"{other.mode!r}; set its mode: {mode}"
            )
        if other.block_seconds != layout.block_seconds:
            raise BuildError(
                f"{where} has {other.block_seconds} s blocks, {layout.name!r} "
                f"{layout.block_seconds} s; the modes of one experiment share the block length"
            )
        by_name = {s.name: s.expert for s in layout.segments}
        by_role: dict[str, set[str]] = {}
        for s in layout.segments:
            by_role.setdefault(s.role, set()).add(s.expert)
        segments = []
        for s in other.segments:
            experts = {by_name[s.name]} if s.name in by_name else by_role.get(s.role, set())
            if len(experts) != 1:
                raise BuildError(
                    f"{where}: segment {s.name!r} (role {s.role!r}) has no one expert to take from "
                    f"{layout.name!r} (candidates: {sorted(experts)}); name its expert in the "
                    "config or give the default layout a segment of that name"
                )
            segments.append(replace(s, expert=experts.pop()))
        out[mode] = TimeBlockLayout(
            block_seconds=other.block_seconds,
            segments=tuple(segments),
            prompt=layout.prompt,
            mode=mode,
            experts=layout.experts,
            name=other.name,
        )
    return out


def _plugin_group(system: System, key: str, kind: str) -> dict[str, Any]:
    nodes = system.cfg.get(key) or {}
    out = getattr(system, key)
    for n in nodes:  # in config order; later nodes may _refs_ earlier ones of the same group
        if nodes[n] is None:  # `modalities.speech: null`: switched off by the experiment
            continue
        out[str(n)] = instantiate_plugin(kind, nodes[n], f"{key}.{n}", system)
    return out


def build(cfg: DictConfig, *, parts: Collection[str] | None = None) -> System:
    """Turn a composed config (``sa_moe.conf.compose([...])``) into a ``System``.

    parts: which of ``PARTS`` to build (default: all that the config names). Order: experts,
    tokenizers, encoders, modalities, layout (+ the vocabulary, ``attach_vocabulary``), env (+ the
    modalities bound to it).
    """
    wanted = set(PARTS if parts is None else parts)
    unknown = wanted - set(PARTS)
    if unknown:
        raise BuildError(f"build(parts=...): unknown part(s) {sorted(unknown)}; parts: {PARTS}")
    system = System(cfg=cfg)
    if "model" in wanted or "layout" in wanted:
        system.experts = build_experts(cfg)
    token = _BUILDING.set(system.experts)
    try:
        if wanted & {"tokenizers", "modalities"}:
            _plugin_group(system, "tokenizers", "tokenizer")
        if wanted & {"encoders", "modalities"}:
            _plugin_group(system, "encoders", "encoder")
        if "modalities" in wanted:
            _plugin_group(system, "modalities", "modality")
            by_spec: dict[str, str] = {}
            for n, m in system.modalities.items():
                spec = _spec_name(n, m)
                if spec in by_spec:
                    raise BuildError(
                        f"modalities.{by_spec[spec]} and modalities.{n} both build modality "
                        f"{spec!r}; a layout segment names one modality: keep one of the two"
                    )
                by_spec[spec] = n
            system.modalities = {spec: system.modalities[n] for spec, n in by_spec.items()}
        env = None
        if "env" in wanted and cfg.get("env") is not None:
            env = instantiate_plugin("env", cfg.env, "env", system)
        if "layout" in wanted and cfg.get("layout") is not None and system.experts:
            layout = build_layout(cfg, list(system.experts))
            system = System.assemble(
                system.experts,
                layout,
                system.modalities,
                tokenizers=system.tokenizers,
                encoders=system.encoders,
                env=env,
                cfg=cfg,
                layouts=mode_layouts(layout),
            )
        else:
            if system.experts:
                from sa_moe.model import SAMoE

                system.model = SAMoE(list(system.experts.values()))
            system.env = env
        if "voice" in wanted:
            if cfg.get("voice") is not None:
                system.voice = instantiate_plugin("voice", cfg.voice, "voice", system)
            if cfg.get("speech_output") is not None:
                system.speech_output = instantiate_plugin(
                    "speech_output", cfg.speech_output, "speech_output", system
                )
    finally:
        _BUILDING.reset(token)
    return system


def _spec_name(key: str, modality: Any) -> str:
    spec = getattr(modality, "spec", None)
    if spec is None:
        raise BuildError(
            f"modalities.{key}: built {type(modality).__name__}, which is not a modality (no "
            "`spec`); a modality plugin subclasses sa_moe.modality.Modality"
        )
    return spec.name


def parameter_counts(system: System) -> Mapping[str, int]:
    """Parameters per expert, then per encoder (``encoder:NAME``) and modality (``modality:NAME``).

    A tensor is counted once, under the first owner: a modality that holds its encoder and
    expert (the speech modality) counts only its own parameters (the adapter).
    """
    counts: dict[str, int] = {}
    seen: set[int] = set()
    owners = [(n, e) for n, e in system.experts.items()]
    owners += [(f"encoder:{n}", e) for n, e in system.encoders.items()]
    owners += [(f"modality:{n}", m) for n, m in system.modalities.items()]
    for name, module in owners:
        if not isinstance(module, torch.nn.Module):
            continue
        own = [p for p in module.parameters() if id(p) not in seen]
        seen.update(id(p) for p in own)
        counts[name] = sum(p.numel() for p in own)
    return counts
