"""The plugin contract: the hooks a plugin implements (read this file to write a plugin).

A plugin is any module (or object) with functions marked ``@hookimpl`` whose names are the hook
names below. The host calls each ``sa_moe_register_*`` hook with a ``register`` callback; the
plugin calls it once per thing it provides::

    from sa_moe.registry import hookimpl

    @hookimpl
    def sa_moe_register_envs(register):
        register("tabletop", "sa_moe.plugins.envs.tabletop:TabletopEnv", description="...")

``register(name, target, **meta)``:

- ``name``: the name configs use (``env: {_plugin_: tabletop}``); letters, digits, ``_ . -``.
- ``target``: the object itself or, better, a lazy ``"package.module:attr"`` string, imported
  only when somebody looks the name up (so listing plugins never imports torch models).
- ``meta``: free-form keyword metadata (``description=...`` is shown by ``sa-moe plugins``).

The host owns duplicates and ordering: registering a name that another plugin already took is an
error naming both plugins. ``sa_moe_config_searchpath()`` returns directories (paths or
``pkg://module.path`` URLs) holding Hydra config groups; they are appended to Hydra's search path,
so a pip-installed plugin contributes ``expert=...``/``experiment=...`` options with no extra step.

Third-party packages expose their plugin module through the entry-point group ``sa_moe``::

    [project.entry-points.sa_moe]
    touch = "sa_moe_touch.plugin"
"""

from __future__ import annotations

from typing import Any, Protocol

import pluggy

PROJECT = "sa_moe"
ENTRY_POINT_GROUP = "sa_moe"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


class Register(Protocol):
    """The callback passed to every ``sa_moe_register_*`` hook."""

    def __call__(self, name: str, target: Any, /, **meta: Any) -> None:
        """Register ``target`` (an object or a lazy ``"module:attr"`` string) under ``name``."""


@hookspec
def sa_moe_register_modalities(register: Register) -> None:
    """Register modalities: ``sa_moe.modality.Modality`` subclasses (their ``spec`` is the
    segment kind: boundary tokens, unit, ids or embeddings), built from ``modalities.<name>``."""


@hookspec
def sa_moe_register_tokenizers(register: Register) -> None:
    """Register tokenizers (discrete codecs: text BPE, FAST actions, image VQ, ...)."""


@hookspec
def sa_moe_register_encoders(register: Register) -> None:
    """Register encoders (continuous stream -> embeddings, e.g. streaming speech encoders)."""


@hookspec
def sa_moe_register_experts(register: Register) -> None:
    """Register expert builders: ``builder(name, context, **params) -> sa_moe.model.Expert``.

    ``context`` is a ``sa_moe.build.ExpertContext`` (size, dtype, paths, experts built so far).
    """


@hookspec
def sa_moe_register_voices(register: Register) -> None:
    """Register voices: text -> the user's speech, for data and spoken scripts
    (``synthesize(text, seed) -> float32 [samples]`` at ``sample_rate``; espeak-ng built in)."""


@hookspec
def sa_moe_register_speech_outputs(register: Register) -> None:
    """Register speech outputs: the model's own voice, streaming
    (``start(batch) / step(hidden [N, d], text_ids) -> waveform chunk / reset``)."""


@hookspec
def sa_moe_register_envs(register: Register) -> None:
    """Register simulators / robot environments (gymnasium-style)."""


@hookspec
def sa_moe_register_tasks(register: Register) -> None:
    """Register task generators (episode sources for training and evaluation)."""


@hookspec
def sa_moe_register_architectures(register: Register) -> None:
    """Register architecture adapters under an HF ``model_type`` (``"llama"``, ``"gemma2"``):
    a ``sa_moe.architectures.Architecture`` subclass, built as ``adapter(config)`` by ``Expert``
    for checkpoints of that family (docs/plugins.md, "Architecture adapters")."""


@hookspec
def sa_moe_config_searchpath() -> list[str] | str | None:
    """Return directories (filesystem paths or ``pkg://`` URLs) of Hydra config groups."""


# kind (singular, as used by ``lookup(kind, name)``) -> the hook that fills its registry
KIND_HOOKS: dict[str, str] = {
    "modality": "sa_moe_register_modalities",
    "tokenizer": "sa_moe_register_tokenizers",
    "encoder": "sa_moe_register_encoders",
    "expert": "sa_moe_register_experts",
    "voice": "sa_moe_register_voices",
    "speech_output": "sa_moe_register_speech_outputs",
    "env": "sa_moe_register_envs",
    "task": "sa_moe_register_tasks",
    "architecture": "sa_moe_register_architectures",
}
KINDS: tuple[str, ...] = tuple(KIND_HOOKS)
