"""Export a trained checkpoint: each expert merged as a Hugging Face model, the parts beside.

    result = export_checkpoint("runs/tiny", "exports/tiny")   # sa-moe export runs/tiny out=...

Layout of an export (safetensors + JSON + YAML only; no pickle anywhere)::

    export.json                format sa-moe.export/1: experiment, size, seed, step, the source
                               checkpoint, per expert its directory, vocabulary and merged LoRA,
                               per part its files, and {path: {bytes, sha256}} of every other
                               file (written last: its presence means the export is complete)
    config.yaml                the checkpoint's config (data; read back with yaml.safe_load)
    paths.yaml                 a ready-made ``paths:`` snippet (``paths.<source>`` per expert)
    experts/<name>/            ``save_pretrained``: config.json, model.safetensors,
                               generation_config.json, and the tokenizer when the expert has one
    parts/<prefix>.safetensors every other part's state (``encoders.speech``: the speech encoder,
                               ``encoders.speech_frontend``: the adapter; a sub-module that is
                               another part or an expert is left to that one)
    parts/<prefix>.json        its class (for the reader; never imported), config node, kinds

The checkpoint is loaded into a system built from its own config (read as data,
``sa_moe.checkpoints``), LoRA is merged into each expert's base weights (what peft's
``merge_and_unload`` does, on the decoder the adapters were injected into), and each expert is
written with ``save_pretrained``: ``AutoModelForCausalLM.from_pretrained(DIR/experts/<name>)``
loads it alone (families that ``AutoModelForCausalLM`` does not map, like Emu3's text model, load
with the class in ``config.json``'s ``architectures``). ``checkpoint=DIR`` loads the whole
export back (``sa-moe run experiment=X checkpoint=DIR``).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
import yaml
from safetensors.torch import save_file
from torch import nn

from sa_moe.checkpoints import (
    CONFIG_FILE,
    EXPORT_FILE,
    EXPORT_FORMAT,
    PICKLE_SUFFIXES,
    CheckpointLoadError,
    CheckpointRef,
    open_checkpoint,
    sha256,
    system_from_checkpoint,
)
from sa_moe.errors import SaMoeError

if TYPE_CHECKING:
    from sa_moe.build import System
    from sa_moe.model import Expert

PATHS_FILE = "paths.yaml"


class ExportError(SaMoeError, ValueError):
    """An export that cannot be written (names the directory and the way out)."""


@dataclass
class ExportResult:
    """What ``export_checkpoint`` wrote: ``out``, the source ``ref``, ``seconds``, ``bytes`` (all
    files), expert directories and part files by name."""

    out: Path
    ref: CheckpointRef
    seconds: float
    bytes: int
    experts: dict[str, Path] = field(default_factory=dict)
    parts: dict[str, Path] = field(default_factory=dict)


# ---------------------------------------------------------------------------- LoRA
def merge_lora(expert: Expert) -> int:
    """Merge every LoRA adapter of ``expert`` into its base weights and put the base layers back
    in place (peft's ``merge_and_unload`` for adapters injected with ``inject_adapter_in_model``
    into the decoder); returns the number of layers merged. The forward is unchanged (to fp32
    rounding) and the parameter names become the plain HF ones."""
    from peft.tuners.tuners_utils import BaseTunerLayer

    root = expert.decoder
    tuners = [(n, m) for n, m in root.named_modules() if isinstance(m, BaseTunerLayer)]
    for name, module in tuners:
        if not hasattr(module, "base_layer"):
            raise ExportError(
                f"expert {expert.name!r}: adapter layer {name} ({type(module).__name__}) has no "
                "base layer to merge into; only LoRA on linear layers is exported"
            )
        module.merge(safe_merge=True)  # refuses NaNs
        parent_name, _, child = name.rpartition(".")
        parent = root.get_submodule(parent_name) if parent_name else root
        setattr(parent, child, module.get_base_layer())
    for holder in (root, expert.hf_model):
        if hasattr(holder, "peft_config"):
            del holder.peft_config
    left = [n for n, _ in expert.named_parameters() if "lora_" in n or ".base_layer." in n]
    if left:
        raise ExportError(f"expert {expert.name!r}: LoRA tensors left after merging: {left[:3]}")
    return len(tuners)


# ---------------------------------------------------------------------------- parts
def system_parts(system: System) -> dict[str, nn.Module]:
    """``{prefix: module}`` of every part around the experts that is a module with state:
    ``encoders.<name>``, ``modalities.<name>``, ``speech_output``."""
    out: dict[str, nn.Module] = {}
    for group in ("encoders", "modalities"):
        for name, m in getattr(system, group).items():
            if isinstance(m, nn.Module):
                out[f"{group}.{name}"] = m
    if isinstance(system.speech_output, nn.Module):
        out["speech_output"] = system.speech_output
    return out


def _skips(module: nn.Module, others: list[nn.Module]) -> list[str]:
    """Names of ``module``'s sub-modules that are one of ``others`` (saved by their owner)."""
    ids = {id(o) for o in others if o is not module}
    skip: list[str] = []
    for n, sub in module.named_modules():
        if n and id(sub) in ids and not any(n.startswith(s + ".") for s in skip):
            skip.append(n)
    return skip


def _part_state(module: nn.Module, skip: list[str]) -> dict[str, torch.Tensor]:
    return {
        k: v.detach().contiguous().cpu()
        for k, v in module.state_dict().items()
        if not any(k.startswith(s + ".") for s in skip)
    }


def _config_node(config: dict[str, Any], prefix: str) -> Any:
    node: Any = config
    for part in prefix.split("."):
        node = node.get(part) if isinstance(node, dict) else None
    return node


# ---------------------------------------------------------------------------- writing
def _files(root: Path) -> dict[str, dict[str, Any]]:
    return {
        str(f.relative_to(root)): {"bytes": f.stat().st_size, "sha256": sha256(f)}
        for f in sorted(root.rglob("*"))
        if f.is_file() and f.name != EXPORT_FILE
    }


def _paths_snippet(ref: CheckpointRef, out: Path, experts: dict[str, dict[str, Any]]) -> str:
    by_source: dict[str, list[str]] = {}
    for name, meta in experts.items():
        if meta.get("source"):
            by_source.setdefault(meta["source"], []).append(name)
    lines = [
        f"# sa-moe export of {ref.path} (experiment {ref.experiment}, size {ref.size}"
        + (f", step {ref.step})" if ref.step is not None else ")"),
        "# The whole export (experts, adapter, encoder), at the size it was trained at:",
        f"#   sa-moe run experiment={ref.experiment} size={ref.size} checkpoint={out}",
        "# Each expert alone is a local save_pretrained checkpoint: at size=paper these paths",
        "# load them (the parts above still come from checkpoint=DIR):",
        "#   sa-moe run experiment="
        + str(ref.experiment)
        + " size=paper "
        + " ".join(f"paths.{s}={out / 'experts' / n[0]}" for s, n in by_source.items()),
        "paths:",
    ]
    for source, names in by_source.items():
        if len(names) > 1:
            lines.append(f"  # experts {names} share source {source!r}; this path is {names[0]}'s")
        lines.append(f"  {source}: {json.dumps(str(out / 'experts' / names[0]))}")
    return "\n".join(lines) + "\n"


def _check_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ExportError(
            f"out={out} exists and is not an empty directory; an export is written into a new "
            "one: choose another out= (or remove it)"
        )


def export_checkpoint(
    checkpoint: str | Path | CheckpointRef,
    out: str | Path,
    *,
    trust_dcp: bool = False,
) -> ExportResult:
    """Write the export of ``checkpoint`` (a training out, a step directory or an export) into
    ``out`` (new or empty), through ``out.tmp`` renamed when complete."""
    t0 = time.perf_counter()
    ref = (
        checkpoint
        if isinstance(checkpoint, CheckpointRef)
        else open_checkpoint(checkpoint, trust_dcp=trust_dcp)
    )
    out = Path(out)
    _check_out(out)
    system = system_from_checkpoint(ref)
    for m in (system.model, *system_parts(system).values()):
        m.eval()
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "experts").mkdir(parents=True)
    (tmp / "parts").mkdir()
    config = ref.config
    experts: dict[str, dict[str, Any]] = {}
    lora: dict[str, dict[str, Any]] = {}
    for name, expert in system.experts.items():
        node = (config.get("experts") or {}).get(name) or {}
        merged = merge_lora(expert)
        if merged:
            lora[name] = {**dict(node.get("lora") or {}), "merged_layers": merged}
        d = tmp / "experts" / name
        hf = expert.hf_model
        auto = _auto_loadable(hf.config.model_type)
        hf.config.sa_moe = {
            "format": EXPORT_FORMAT,
            "expert": name,
            "added_tokens": dict(expert.added_tokens),
            "base_vocab_size": int(expert.base_vocab_size),
        }
        with _quiet_transformers():
            expert.save_pretrained(d)
        experts[name] = {
            "dir": f"experts/{name}",
            "source": node.get("source"),
            "model_type": hf.config.model_type,
            "architectures": list(hf.config.architectures or [type(hf).__name__]),
            "load_with": "AutoModelForCausalLM"
            if auto
            else f"transformers.{(hf.config.architectures or [type(hf).__name__])[0]}",
            "vocab_size": int(expert.vocab_size),
            "base_vocab_size": int(expert.base_vocab_size),
            "added_tokens": dict(expert.added_tokens),
            "tokenizer": (d / "tokenizer_config.json").is_file(),
            "parameters": sum(p.numel() for p in hf.parameters()),
        }
    parts: dict[str, dict[str, Any]] = {}
    others = [*system.experts.values(), *system_parts(system).values()]
    for prefix, module in system_parts(system).items():
        skip = _skips(module, others)
        state = _part_state(module, skip)
        if not state:
            continue
        save_file(state, str(tmp / "parts" / f"{prefix}.safetensors"))
        info = {
            "prefix": prefix,
            "class": f"{type(module).__module__}.{type(module).__qualname__}",
            "config": _config_node(config, prefix),
            "skip": skip,
            "tensors": {k: list(v.shape) for k, v in state.items()},
        }
        kinds = getattr(module, "parameter_kinds", None)
        if callable(kinds):
            info["kinds"] = dict(kinds())
        (tmp / "parts" / f"{prefix}.json").write_text(json.dumps(info, indent=1, default=str))
        parts[prefix] = {
            "file": f"parts/{prefix}.safetensors",
            "config": f"parts/{prefix}.json",
            "skip": skip,
            "tensors": len(state),
        }
    (tmp / CONFIG_FILE).write_text(yaml.safe_dump(config, sort_keys=False))
    (tmp / PATHS_FILE).write_text(_paths_snippet(ref, out.resolve(), experts))
    pickles = [str(f.relative_to(tmp)) for f in tmp.rglob("*") if f.suffix in PICKLE_SUFFIXES]
    if pickles:
        shutil.rmtree(tmp)
        raise ExportError(
            f"export of {ref.path}: save_pretrained wrote files that can hold pickles "
            f"({pickles}); an export is safetensors + JSON only (check the transformers version)"
        )
    source = {"path": str(ref.path.resolve()), "kind": ref.kind, "step": ref.step}
    if ref.kind == "train":
        source["model_sha256"] = ref.manifest["files"]["model.safetensors"]["sha256"]
    doc = {
        "format": EXPORT_FORMAT,
        "experiment": ref.experiment,
        "size": ref.size,
        "seed": ref.seed,
        "step": ref.step,
        "source": source,
        "lora": lora,
        "experts": experts,
        "parts": parts,
        "files": _files(tmp),
    }
    with open(tmp / EXPORT_FILE, "w") as f:  # last: its presence means the rest is there
        f.write(json.dumps(doc, indent=1))
        f.flush()
        os.fsync(f.fileno())
    if out.exists():
        out.rmdir()
    out.parent.mkdir(parents=True, exist_ok=True)
    os.replace(tmp, out)
    total = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    return ExportResult(
        out,
        ref,
        time.perf_counter() - t0,
        total,
        {n: out / m["dir"] for n, m in experts.items()},
        {p: out / m["file"] for p, m in parts.items()},
    )


@contextlib.contextmanager
def _quiet_transformers() -> Iterator[None]:
    """No transformers progress bars (one per save or load) inside the block."""
    from transformers.utils import logging as hf_logging

    was = hf_logging.is_progress_bar_enabled()
    hf_logging.disable_progress_bar()
    try:
        yield
    finally:
        if was:
            hf_logging.enable_progress_bar()


def _auto_loadable(model_type: str) -> bool:
    """Whether ``AutoModelForCausalLM`` maps ``model_type``."""
    from transformers.models.auto.modeling_auto import MODEL_FOR_CAUSAL_LM_MAPPING_NAMES

    return model_type in MODEL_FOR_CAUSAL_LM_MAPPING_NAMES


def load_exported_expert(path: str | Path) -> nn.Module:
    """An exported expert directory loaded with plain ``transformers`` (no sa-moe code):
    ``AutoModelForCausalLM``, or the class its ``config.json`` names when that has no mapping."""
    import transformers
    from transformers import AutoConfig, AutoModelForCausalLM

    path = Path(path)
    if not (path / "config.json").is_file():
        raise CheckpointLoadError(f"{path} is not an exported expert (no config.json)")
    config = AutoConfig.from_pretrained(path, local_files_only=True)
    cls = AutoModelForCausalLM
    if not _auto_loadable(config.model_type):
        cls = getattr(transformers, (config.architectures or [""])[0], None)
        if cls is None:
            raise CheckpointLoadError(
                f"{path}: transformers has no class {config.architectures} for model_type "
                f"{config.model_type!r}"
            )
    with _quiet_transformers():
        return cls.from_pretrained(path, local_files_only=True).eval()


__all__ = [
    "ExportError",
    "ExportResult",
    "export_checkpoint",
    "load_exported_expert",
    "merge_lora",
    "system_parts",
]
