"""Training checkpoints: what trains, the optimiser, the schedule, RNG and data position.

Layout of ``out/checkpoints/`` (safetensors + JSON + YAML only: nothing is unpickled, no
``torch.load``, so loading a checkpoint executes nothing it contains)::

    <step>/model.safetensors       every trainable parameter by name (``TrainParam.name``); a
                                   ``new_token_rows`` matrix holds only its trained rows
    <step>/optimizer.safetensors   AdamW state tensors, ``<param name>::exp_avg`` etc. (rows
                                   likewise)
    <step>/rng.safetensors         ``torch_cpu`` (and ``torch_cuda.<i>``) generator states
    <step>/state.json              step, data position {epoch, offset}, the optimiser's param
                                   groups (hyperparameters, parameter names) and scalar state,
                                   python's and numpy's RNG states, the rows of row-masked
                                   parameters, the data's fingerprints, the last metrics
    <step>/config.yaml             the resolved config of the run
    <step>/manifest.json           {"format", "step", "files": {name: {"bytes", "sha256"}}},
                                   written last
    last                           the step of the newest checkpoint, updated after it is in place

A run of several processes (``sa_moe.train.distributed``) adds ``rng.rank<r>.safetensors`` and
``rng.rank<r>.json`` per rank ``r > 0`` (rank 0's are the files above) and records
``distributed: {strategy, world}`` in ``state.json``. With FSDP the sharded weights and optimizer
state are a ``torch.distributed.checkpoint`` (DCP) directory ``dcp/`` instead of
``optimizer.safetensors``; ``model.safetensors`` then holds the trained weights gathered on rank 0
(what ``train.init`` and export read). DCP metadata is pickled: such a checkpoint is local resume
state, loaded only from the run's own ``out`` (or with ``train.trust_dcp=true``).

A checkpoint is written into ``<step>.tmp/``, renamed to ``<step>/`` (``os.replace``), then
``last`` is rewritten, then all but the newest ``keep`` checkpoints are removed. Resuming takes
the newest checkpoint whose files match its manifest (sizes and SHA-256); one that does not (a
truncated file, a missing manifest) is skipped with a ``CheckpointWarning`` for the one before.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from omegaconf import DictConfig, ListConfig, OmegaConf
from safetensors.torch import load_file, save_file

from sa_moe.errors import SaMoeError
from sa_moe.train.params import TrainParam

FORMAT = "sa-moe.train-checkpoint/1"
CHECKPOINTS = "checkpoints"
LAST = "last"
MANIFEST = "manifest.json"
MODEL, OPTIMIZER, RNG, STATE, CONFIG = (
    "model.safetensors",
    "optimizer.safetensors",
    "rng.safetensors",
    "state.json",
    "config.yaml",
)
#: the DCP directory of an FSDP checkpoint
DCP = "dcp"


class CheckpointError(SaMoeError, ValueError):
    """A checkpoint that cannot be resumed from (names it and the way out)."""


class ResumeConfigError(CheckpointError):
    """Resuming with a config that differs in keys that must match."""


class CheckpointWarning(UserWarning):
    """A checkpoint skipped on resume (corrupt or incomplete)."""


# ---------------------------------------------------------------------------- config as data
def resolved_config(cfg: DictConfig) -> dict[str, Any]:
    """``cfg`` as plain data, every interpolation resolved that can be outside ``build``
    (``${expert:...}`` stays as written)."""

    def walk(node: Any) -> Any:
        if isinstance(node, DictConfig):
            raw = OmegaConf.to_container(node, resolve=False)
            out = {}
            for k in node.keys():
                try:
                    v = node[k]
                except Exception:  # an interpolation only build() resolves, a ??? value
                    out[str(k)] = raw[k]
                    continue
                out[str(k)] = walk(v)
            return out
        if isinstance(node, ListConfig):
            raw = OmegaConf.to_container(node, resolve=False)
            out_list = []
            for i in range(len(node)):
                try:
                    out_list.append(walk(node[i]))
                except Exception:
                    out_list.append(raw[i])
            return out_list
        return node

    return walk(cfg)


def config_yaml(config: Mapping[str, Any]) -> str:
    """Plain config data -> YAML text (read back with ``yaml.safe_load``, never as OmegaConf)."""
    return yaml.safe_dump(dict(config), sort_keys=False, default_flow_style=None)


def _flatten(x: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(x, Mapping) and x:
        out: dict[str, Any] = {}
        for k, v in x.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: x}


def config_differences(
    old: Mapping[str, Any], new: Mapping[str, Any], allowed: Sequence[str] = ()
) -> list[str]:
    """Dotted keys whose values differ between two plain configs, as ``key: old -> new``,
    except ``allowed`` keys (and their sub-keys)."""
    a, b = _flatten(old), _flatten(new)

    def free(k: str) -> bool:
        return any(k == p or k.startswith(p + ".") for p in allowed)

    out = []
    for k in sorted(set(a) | set(b)):
        if free(k):
            continue
        x, y = a.get(k, "<absent>"), b.get(k, "<absent>")
        if x != y:
            out.append(f"{k}: {x!r} -> {y!r}")
    return out


# ---------------------------------------------------------------------------- files
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_json(path: Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=1, sort_keys=True))


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and ``os.replace``."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def checkpoint_steps(root: Path) -> list[int]:
    """Steps of the checkpoint directories under ``root`` (``out/checkpoints``), newest first
    (complete or not; ``.tmp`` directories are not checkpoints)."""
    if not root.is_dir():
        return []
    return sorted(
        (int(p.name) for p in root.iterdir() if p.is_dir() and p.name.isdigit()), reverse=True
    )


def verify(path: Path) -> list[str]:
    """What is wrong with the checkpoint directory ``path`` (empty: it matches its manifest)."""
    manifest = path / MANIFEST
    if not manifest.is_file():
        return [f"no {MANIFEST} (an incomplete save)"]
    try:
        doc = json.loads(manifest.read_text())
    except ValueError as exc:
        return [f"{MANIFEST} is not JSON ({exc})"]
    if doc.get("format") != FORMAT:
        return [f"format {doc.get('format')!r}, expected {FORMAT!r}"]
    problems = []
    for name, meta in sorted(doc.get("files", {}).items()):
        f = path / name
        if not f.is_file():
            problems.append(f"{name} is missing")
            continue
        size = f.stat().st_size
        if size != meta["bytes"]:
            problems.append(f"{name} has {size} bytes, the manifest says {meta['bytes']}")
        elif _sha256(f) != meta["sha256"]:
            problems.append(f"{name} does not match its sha256")
    return problems


def find_checkpoint(
    where: Path, warn: Callable[[str], None] | None = None
) -> tuple[Path, dict[str, Any]] | None:
    """The newest valid checkpoint under ``where`` (a run's ``out``, its ``checkpoints/``, or
    one step directory) and its manifest; each invalid newer one is warned about and skipped."""
    where = Path(where)
    if any((where / f).is_file() for f in (MANIFEST, STATE, MODEL)):  # one step directory
        candidates = [where]
    else:
        root = where / CHECKPOINTS if (where / CHECKPOINTS).is_dir() else where
        candidates = [root / str(s) for s in checkpoint_steps(root)]
    for path in candidates:
        problems = verify(path)
        if not problems:
            return path, json.loads((path / MANIFEST).read_text())
        msg = f"checkpoint {path} is skipped: {'; '.join(problems)}" + (
            "; resuming from the one before" if path != candidates[-1] else ""
        )
        warnings.warn(msg, CheckpointWarning, stacklevel=2)
        if warn is not None:
            warn(msg)
    return None


# ---------------------------------------------------------------------------- RNG
def rng_state() -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(tensors, JSON) of python's, numpy's and torch's (CPU, every CUDA device) RNG states."""
    tensors = {"torch_cpu": torch.get_rng_state()}
    if torch.cuda.is_available():
        for i, s in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"torch_cuda.{i}"] = s
    version, internal, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    doc = {
        "python": {"version": version, "state": list(internal), "gauss_next": gauss},
        "numpy": {
            "kind": kind,
            "keys": [int(k) for k in keys],
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
    }
    return tensors, doc


def set_rng_state(tensors: Mapping[str, torch.Tensor], doc: Mapping[str, Any]) -> None:
    """Restore what ``rng_state`` returned."""
    py = doc["python"]
    random.setstate((py["version"], tuple(py["state"]), py["gauss_next"]))
    n = doc["numpy"]
    np.random.set_state(
        (
            n["kind"],
            np.array(n["keys"], dtype=np.uint32),
            n["pos"],
            n["has_gauss"],
            n["cached_gaussian"],
        )
    )
    torch.set_rng_state(tensors["torch_cpu"])
    cuda = sorted(k for k in tensors if k.startswith("torch_cuda."))
    if cuda and torch.cuda.is_available():
        states = [tensors[k] for k in cuda]
        if len(states) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(states)


# ---------------------------------------------------------------------------- optimiser
def _plain_json(x: Any) -> Any:
    if isinstance(x, tuple | list):
        return [_plain_json(v) for v in x]
    if isinstance(x, torch.Tensor):
        return x.item()
    return x


def optimizer_state(
    optimizer: torch.optim.Optimizer, params: Sequence[TrainParam]
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(tensors by ``<name>::<key>``, JSON of param groups and scalar state) of ``optimizer``
    over ``params`` (in the optimiser's order)."""
    by_param = {id(tp.param): tp for tp in params}
    sd = optimizer.state_dict()
    index_name: dict[int, str] = {}
    k = 0
    for group in optimizer.param_groups:
        for p in group["params"]:
            index_name[k] = by_param[id(p)].name
            k += 1
    rows = {tp.name: tp.rows for tp in params if tp.rows is not None}
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for idx, st in sd["state"].items():
        name = index_name[int(idx)]
        for key, v in st.items():
            if isinstance(v, torch.Tensor):
                t = v.detach()
                if name in rows and t.dim() > 0:
                    t = t[rows[name].to(t.device)]
                tensors[f"{name}::{key}"] = t.contiguous().cpu()
            else:
                scalars.setdefault(name, {})[key] = _plain_json(v)
    groups = []
    for group in sd["param_groups"]:
        g = {k: _plain_json(v) for k, v in group.items() if k != "params"}
        g["params"] = [index_name[int(i)] for i in group["params"]]
        groups.append(g)
    return tensors, {"param_groups": groups, "scalars": scalars}


def load_optimizer_state(
    optimizer: torch.optim.Optimizer,
    params: Sequence[TrainParam],
    tensors: Mapping[str, torch.Tensor],
    doc: Mapping[str, Any],
    where: str,
) -> None:
    """Put what ``optimizer_state`` saved back into ``optimizer`` (built over ``params``)."""
    names = [n for g in optimizer.param_groups for n in g.get("names", [])]
    by_name = {tp.name: tp for tp in params}
    saved = [n for g in doc["param_groups"] for n in g["params"]]
    if saved != names:
        missing, extra = sorted(set(names) - set(saved)), sorted(set(saved) - set(names))
        raise CheckpointError(
            f"{where}: the optimiser state covers other parameters than this run trains "
            f"(not saved: {missing[:5]}, not trained now: {extra[:5]}); resume with the "
            "recipe that wrote it"
        )
    index = {n: i for i, n in enumerate(names)}
    state: dict[int, dict[str, Any]] = {}
    for key, t in tensors.items():
        name, _, part = key.partition("::")
        tp = by_name[name]
        if tp.rows is not None and t.dim() > 0:
            full = torch.zeros_like(tp.param, dtype=t.dtype)
            full[tp.rows] = t.to(full.device)
            t = full
        state.setdefault(index[name], {})[part] = t
    for name, sc in doc.get("scalars", {}).items():
        state.setdefault(index[name], {}).update(sc)
    groups = []
    for g in doc["param_groups"]:
        group = {k: (tuple(v) if k == "betas" else v) for k, v in g.items() if k != "params"}
        group["params"] = [index[n] for n in g["params"]]
        groups.append(group)
    optimizer.load_state_dict({"state": state, "param_groups": groups})


# ---------------------------------------------------------------------------- save / load
@dataclass
class Loaded:
    """What a checkpoint restored: its directory, step and ``state.json``."""

    path: Path
    step: int
    state: dict[str, Any]


def begin_checkpoint(out: Path, step: int) -> Path:
    """The empty ``out/checkpoints/<step>.tmp/`` a checkpoint is written into (stale ``.tmp``
    directories of an interrupted save removed first)."""
    root = Path(out) / CHECKPOINTS
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob("*.tmp"):
        if stale.is_dir():
            shutil.rmtree(stale, ignore_errors=True)
    tmp = root / f"{step}.tmp"
    tmp.mkdir()
    return tmp


def write_weights(tmp: Path, weights: Mapping[str, torch.Tensor]) -> None:
    """``model.safetensors``: the trained tensors by ``TrainParam.name``."""
    save_file({k: v.contiguous().cpu() for k, v in weights.items()}, str(tmp / MODEL))


def rng_files(rank: int) -> tuple[str, str | None]:
    """(tensors file, JSON file or None: in ``state.json``) of rank ``rank``'s RNG states."""
    return (RNG, None) if rank == 0 else (f"rng.rank{rank}.safetensors", f"rng.rank{rank}.json")


def write_rng(tmp: Path, rank: int = 0) -> dict[str, Any]:
    """Write this process's RNG states as rank ``rank``'s; returns the JSON part (rank 0 keeps it
    in ``state.json``, other ranks write ``rng.rank<r>.json``)."""
    rng_tensors, rng_doc = rng_state()
    tensors, doc = rng_files(rank)
    save_file({k: v.contiguous() for k, v in rng_tensors.items()}, str(tmp / tensors))
    if doc is not None:
        _write_json(tmp / doc, rng_doc)
    return rng_doc


def load_rank_rng(path: Path, rank: int) -> bool:
    """Restore rank ``rank``'s RNG states from checkpoint ``path``; False when it has none (a
    checkpoint of fewer ranks)."""
    tensors, doc = rng_files(rank)
    if doc is None or not (path / tensors).is_file() or not (path / doc).is_file():
        return False
    set_rng_state(load_file(str(path / tensors)), json.loads((path / doc).read_text()))
    return True


def is_dcp(path: Path) -> bool:
    """Whether checkpoint ``path`` keeps its state in a DCP directory (an FSDP run's)."""
    return (Path(path) / DCP).is_dir()


def finish_checkpoint(
    out: Path, step: int, tmp: Path, doc: Mapping[str, Any], config_text: str, keep: int
) -> Path:
    """Write ``state.json`` (``doc``), ``config.yaml`` and the manifest of every file in ``tmp``
    (last), rename ``tmp`` to ``<step>``, update ``last`` and keep the newest ``keep``."""
    root = Path(out) / CHECKPOINTS
    _write_json(tmp / STATE, dict(doc))
    (tmp / CONFIG).write_text(config_text)
    files = {}
    for f in sorted(p for p in tmp.rglob("*") if p.is_file()):
        files[f.relative_to(tmp).as_posix()] = {"bytes": f.stat().st_size, "sha256": _sha256(f)}
    with open(tmp / MANIFEST, "w") as f:  # last: its presence means the rest is there
        f.write(json.dumps({"format": FORMAT, "step": int(step), "files": files}, indent=1))
        f.flush()
        os.fsync(f.fileno())
    final = root / str(step)
    if final.exists():  # a corrupt one of the same step, skipped on resume
        old = root / f"{step}.old.tmp"
        os.replace(final, old)
        shutil.rmtree(old, ignore_errors=True)
    os.replace(tmp, final)
    atomic_write_text(root / LAST, f"{step}\n")
    for s in checkpoint_steps(root)[max(2, int(keep)) :]:
        shutil.rmtree(root / str(s), ignore_errors=True)
    return final


def save_checkpoint(
    out: Path,
    step: int,
    params: Sequence[TrainParam],
    optimizer: torch.optim.Optimizer,
    state: Mapping[str, Any],
    config_text: str,
    keep: int,
) -> Path:
    """Write checkpoint ``step`` under ``out/checkpoints`` atomically; returns its directory."""
    tmp = begin_checkpoint(out, step)
    write_weights(tmp, {tp.name: tp.value() for tp in params})
    opt_tensors, opt_doc = optimizer_state(optimizer, params)
    save_file(opt_tensors, str(tmp / OPTIMIZER))
    rng_doc = write_rng(tmp)
    doc = {
        **dict(state),
        "step": int(step),
        "optimizer": opt_doc,
        "rng": rng_doc,
        "rows": {tp.name: tp.rows.tolist() for tp in params if tp.rows is not None},
    }
    return finish_checkpoint(out, step, tmp, doc, config_text, keep)


def load_checkpoint(
    path: Path, params: Sequence[TrainParam], optimizer: torch.optim.Optimizer | None
) -> Loaded:
    """Load a verified checkpoint into ``params`` (and ``optimizer``) and restore the RNG
    states; returns its ``state.json``. A parameter missing on either side is an error."""
    path = Path(path)
    doc = json.loads((path / STATE).read_text())
    if is_dcp(path):
        raise CheckpointError(
            f"checkpoint {path} was written by FSDP (its state is the DCP directory {DCP}/); "
            "resume it under torchrun with train.strategy=fsdp, or start a new run from its "
            f"weights with train.init={path}"
        )
    weights = load_file(str(path / MODEL))
    names = {tp.name for tp in params}
    missing, extra = sorted(names - set(weights)), sorted(set(weights) - names)
    if missing or extra:
        raise CheckpointError(
            f"checkpoint {path} holds other trainable parameters than this run: not in it "
            f"{missing[:5]}{' ...' if len(missing) > 5 else ''}, not trained now {extra[:5]}"
            f"{' ...' if len(extra) > 5 else ''}; resume with the experiment and recipe that "
            "wrote it"
        )
    rows = doc.get("rows", {})
    with torch.no_grad():
        for tp in params:
            t = weights[tp.name]
            if tp.rows is not None:
                if rows.get(tp.name) != tp.rows.tolist():
                    raise CheckpointError(
                        f"checkpoint {path}: {tp.name} trained rows {rows.get(tp.name)}, this "
                        f"run's added tokens are at rows {tp.rows.tolist()}; the vocabulary differs"
                    )
                tp.param[tp.rows.to(tp.param.device)] = t.to(tp.param.device, tp.param.dtype)
            else:
                if tuple(t.shape) != tuple(tp.param.shape):
                    raise CheckpointError(
                        f"checkpoint {path}: {tp.name} is {tuple(t.shape)}, this run's "
                        f"{tuple(tp.param.shape)}; the model differs"
                    )
                tp.param.copy_(t.to(tp.param.device, tp.param.dtype))
    if optimizer is not None:
        load_optimizer_state(
            optimizer, params, load_file(str(path / OPTIMIZER)), doc["optimizer"], str(path)
        )
    set_rng_state(load_file(str(path / RNG)), doc["rng"])
    return Loaded(path, int(doc["step"]), doc)


def load_weights(path: Path, params: Sequence[TrainParam]) -> tuple[list[str], list[str]]:
    """Start ``params`` (every parameter of a system, trainable or not) from the trained weights
    of the checkpoint ``path`` (a previous stage); returns (loaded, not in this system). Nothing
    in common, or a shape that differs, is an error."""
    path = Path(path)
    weights = load_file(str(path / MODEL))
    rows = json.loads((path / STATE).read_text()).get("rows", {})
    by_name = {tp.name: tp for tp in params}
    loaded, unknown = [], []
    with torch.no_grad():
        for name, t in weights.items():
            tp = by_name.get(name)
            if tp is None:
                unknown.append(name)
                continue
            p = tp.param
            if name in rows:
                r = torch.tensor(rows[name], dtype=torch.long)
                if int(r.max()) >= p.shape[0] or tuple(t.shape[1:]) != tuple(p.shape[1:]):
                    raise CheckpointError(
                        f"train.init={path}: {name} rows {rows[name]} of width "
                        f"{tuple(t.shape[1:])} do not fit this run's {tuple(p.shape)}"
                    )
                p[r.to(p.device)] = t.to(p.device, p.dtype)
            elif tuple(t.shape) != tuple(p.shape):
                raise CheckpointError(
                    f"train.init={path}: {name} is {tuple(t.shape)} there and {tuple(p.shape)} "
                    "here; start from a checkpoint of the same experiment and size"
                )
            else:
                p.copy_(t.to(p.device, p.dtype))
            loaded.append(name)
    if not loaded:
        raise CheckpointError(
            f"train.init={path}: none of its {len(weights)} parameters (e.g. "
            f"{sorted(weights)[:2]}) is in this system; check the experiment and the LoRA kinds"
        )
    return loaded, unknown


def read_config(path: Path) -> dict[str, Any]:
    """The config a checkpoint was written with (plain data; a distributed checkpoint's is the
    run's ``out/config.yaml``)."""
    path = Path(path)
    if not (path / CONFIG).is_file() and (path.parent.parent / CONFIG).is_file():
        path = path.parent.parent
    return yaml.safe_load((path / CONFIG).read_text()) or {}


def recorded_init_step(step: Path) -> str | None:
    """The ``init_step`` a checkpoint's ``state.json`` records (the step directory its run was
    started from), or None (older checkpoints: its config's ``train.init`` is followed)."""
    f = Path(step) / STATE
    if not f.is_file():
        return None
    try:
        return json.loads(f.read_text()).get("init_step")
    except ValueError:
        return None


def init_paths(path: Path, config: dict[str, Any] | None = None, depth: int = 8) -> list[Path]:
    """The checkpoints the one at ``path`` was started from (its config's ``train.init``, that
    one's, ...), the first one first. A run saves only what it trained (stage 3: the speech
    output), so the rest of its weights are there. A missing one is an error naming it."""
    chain: list[Path] = []
    seen = {Path(path).resolve()}
    cur = Path(path)
    while True:
        if config is None:
            config = read_config(cur)
        init = (config.get("train") or {}).get("init")
        config = None
        if init in (None, "", "none"):
            return chain[::-1]
        if len(chain) >= depth:
            raise CheckpointError(f"{path}: its train.init chain is longer than {depth}")
        exact = recorded_init_step(cur)  # the step directory the run really started from
        given = Path(str(init)).expanduser()
        if exact is not None:
            # that very step; a moved run directory: the same step under the given train.init
            moved = given / CHECKPOINTS / Path(exact).name
            given = Path(exact) if Path(exact).exists() else moved
            init = str(given)
        found = find_checkpoint(given) if given.exists() else None
        if found is None:
            raise CheckpointError(
                f"{cur} trained only part of the model, starting from train.init={init}, which "
                f"{'holds no complete checkpoint' if given.exists() else 'no longer exists'}; "
                "the rest of its weights are there: restore that directory (or run from the "
                "directory the relative path was given in), or export the run while it exists "
                "(sa-moe export CKPT out=DIR holds the whole chain)"
            )
        nxt = found[0]
        if nxt.resolve() in seen:
            raise CheckpointError(f"{path}: its train.init chain loops at {init}")
        seen.add(nxt.resolve())
        chain.append(nxt)
        cur = nxt


__all__ = [
    "CHECKPOINTS",
    "DCP",
    "FORMAT",
    "CheckpointError",
    "CheckpointWarning",
    "Loaded",
    "ResumeConfigError",
    "atomic_write_text",
    "begin_checkpoint",
    "checkpoint_steps",
    "config_differences",
    "config_yaml",
    "find_checkpoint",
    "finish_checkpoint",
    "is_dcp",
    "init_paths",
    "load_checkpoint",
    "recorded_init_step",
    "load_rank_rng",
    "load_weights",
    "read_config",
    "resolved_config",
    "rng_files",
    "save_checkpoint",
    "verify",
    "write_rng",
    "write_weights",
]
