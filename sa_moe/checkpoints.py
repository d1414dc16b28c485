"""Trained weights into a built system: ``checkpoint=auto|none|DIR`` for run, eval and export.

    ref = resolve_checkpoint(cfg)                 # checked as data, before anything is built
    system = build_with_checkpoint(cfg, ref)      # build(cfg), then the weights of ``ref``

``DIR`` is one of:

- a training ``out`` (its ``checkpoints/last`` is followed) or one ``checkpoints/<step>``
  directory (``sa_moe.train.checkpoint``: the tensors that trained, by parameter name); LoRA is
  injected from the checkpoint's own ``experts.<name>.lora`` nodes before its tensors load;
- an export (``sa-moe export``, ``sa_moe.train.export``): ``export.json``, each expert merged as a
  Hugging Face ``save_pretrained`` directory and every other part as safetensors + JSON;
- a distributed (DCP) checkpoint directory (a ``.metadata`` file): local resume state whose
  metadata is pickled, refused unless ``train.trust_dcp=true`` and it lies inside the run's own
  ``out``.

Loading executes nothing a checkpoint contains: safetensors, JSON and YAML only (no pickle, no
``torch.load``). Its ``config.yaml`` is parsed with ``yaml.safe_load`` and checked as data
(``check_config_data``): a ``_target_`` or ``_call_`` that sa-moe's own configs do not name, an
unregistered ``_plugin_`` name or an interpolation other than ``${expert:...}`` is refused by key
and value. Every file is checked against its manifest (sizes and SHA-256) first; a truncated or
corrupt one is refused by name. A checkpoint of another experiment, size or vocabulary than the
run's is an error naming both sides.

``checkpoint=auto`` (the default) takes the trained checkpoint that ships for the experiment
and size (``sa_moe/assets/checkpoints/<experiment>-<size>/``, an export); none ships yet, so it
builds the untrained model with a one-line notice. ``checkpoint=none`` builds it silently.
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
import yaml
from omegaconf import DictConfig, OmegaConf, open_dict
from safetensors import safe_open
from safetensors.torch import load_file

from sa_moe.errors import SaMoeError

if TYPE_CHECKING:
    from sa_moe.build import System

EXPORT_FORMAT = "sa-moe.export/1"
EXPORT_FILE = "export.json"
CONFIG_FILE = "config.yaml"
DCP_METADATA = ".metadata"
SHIPPED = "checkpoints"  # under sa_moe/assets: <experiment>-<size>/ holds an export
#: the parts ``build`` makes for a model without an env or voices (export, evaluation on data)
MODEL_PARTS = ("model", "tokenizers", "encoders", "modalities", "layout")
#: file endings that can hold pickles (never written by an export, never read by a load)
PICKLE_SUFFIXES = (".bin", ".pt", ".pth", ".pkl", ".pickle", ".ckpt", ".npy", ".npz")
_EXPERT_INTERPOLATION = re.compile(r"\$\{expert:[A-Za-z0-9_]+(,[A-Za-z0-9_]+)?\}")
#: top-level config node -> the plugin kind its ``_plugin_`` names
_PLUGIN_KINDS = {
    "experts": "expert",
    "tokenizers": "tokenizer",
    "encoders": "encoder",
    "modalities": "modality",
    "env": "env",
    "voice": "voice",
    "speech_output": "speech_output",
}


class CheckpointLoadError(SaMoeError, ValueError):
    """A ``checkpoint=`` that cannot be loaded (names the directory, what is wrong, the way out)."""


class CheckpointMismatchError(CheckpointLoadError):
    """A checkpoint of another experiment, size, vocabulary or model than the run's."""


class UntrustedCheckpointError(CheckpointLoadError):
    """A checkpoint whose config names code to run, or a DCP directory not trusted."""


class CorruptCheckpointError(CheckpointLoadError):
    """A checkpoint whose files do not match its manifest (truncated, edited or incomplete)."""


# ---------------------------------------------------------------------------- the reference
@dataclass
class CheckpointRef:
    """One checkpoint, found and checked: ``path`` (a step, export or DCP directory), ``kind``
    (``train``, ``export`` or ``dcp``), its ``config`` (plain data, checked), ``step`` (of a
    training checkpoint), ``manifest`` (``manifest.json`` / ``export.json``) and ``given`` (as
    the user wrote it)."""

    path: Path
    kind: str
    config: dict[str, Any]
    step: int | None = None
    manifest: dict[str, Any] = field(default_factory=dict)
    given: str = ""

    @property
    def experiment(self) -> str | None:
        """The experiment it was trained as (``name`` of its config)."""
        return self.config.get("name")

    @property
    def size(self) -> str | None:
        """The size it was trained at (``size.name``)."""
        return (self.config.get("size") or {}).get("name")

    @property
    def seed(self) -> int:
        return int(self.config.get("seed") or 0)

    @property
    def label(self) -> str:
        """One line for records: ``<path> (<kind>, step N)``."""
        step = f", step {self.step}" if self.step is not None else ""
        return f"{self.path} ({self.kind}{step})"


# ---------------------------------------------------------------------------- files
def sha256(path: Path) -> str:
    """Hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_problems(root: Path, files: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """What differs between the files under ``root`` and ``files`` ({relative path: {bytes,
    sha256}}); empty when every file matches."""
    problems = []
    for name, meta in sorted(files.items()):
        f = root / name
        if not f.is_file():
            problems.append(f"{name} is missing")
        elif f.stat().st_size != meta["bytes"]:
            problems.append(
                f"{name} has {f.stat().st_size} bytes, the manifest says {meta['bytes']}"
            )
        elif sha256(f) != meta["sha256"]:
            problems.append(f"{name} does not match its sha256")
    return problems


def _read_json(path: Path, where: str) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CorruptCheckpointError(
            f"{where}: {path.name} cannot be read as JSON ({exc}); the checkpoint is incomplete "
            "or corrupt: write it again, or pass another checkpoint="
        ) from None
    if not isinstance(doc, dict):
        raise CorruptCheckpointError(f"{where}: {path.name} is not a JSON object")
    return doc


# ---------------------------------------------------------------------------- config as data
def _config_roots() -> list[Path]:
    """sa-moe's ``conf/`` and every plugin's config directory."""
    import importlib.resources

    from sa_moe.conf import CONF_DIR
    from sa_moe.registry import get_plugin_manager

    roots = [CONF_DIR]
    for entry in get_plugin_manager().config_searchpath():
        kind, _, where = entry.path.partition("://")
        try:
            root = importlib.resources.files(where) if kind == "pkg" else Path(where)
            roots.append(Path(str(root)))
        except (ImportError, TypeError, ValueError):  # a broken plugin is reported elsewhere
            continue
    return roots


@functools.cache
def own_config_values() -> dict[str, frozenset[str]]:
    """``{"_target_": values, "_call_": values}`` named anywhere in sa-moe's own config files
    (and the plugins' config directories): the only ones a checkpoint's config may hold."""
    found: dict[str, set[str]] = {"_target_": set(), "_call_": set()}

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                if k in found and isinstance(v, str):
                    found[k].add(v)
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    for root in _config_roots():
        for f in sorted(root.rglob("*.yaml")) if root.is_dir() else []:
            try:
                walk(yaml.safe_load(f.read_text()))
            except (OSError, yaml.YAMLError):
                continue
    return {k: frozenset(v) for k, v in found.items()}


def _plugin_kind(path: str) -> str | None:
    head = path.split(".")[0]
    if head == "size" and path.endswith("_tokenizer"):
        return "tokenizer"
    return _PLUGIN_KINDS.get(head)


def check_config_data(config: Any, where: str) -> dict[str, Any]:
    """``config`` (a checkpoint's ``config.yaml``, parsed) if it is plain data that names only
    what sa-moe itself would build; else ``UntrustedCheckpointError`` naming each refused key."""
    from sa_moe.registry import KINDS, get_plugin_manager

    if not isinstance(config, dict):
        raise UntrustedCheckpointError(
            f"{where}: {CONFIG_FILE} is not a mapping ({type(config).__name__}); it is not a "
            "sa-moe checkpoint config"
        )
    own = own_config_values()
    manager = get_plugin_manager()
    problems: list[str] = []

    def registered(kind: str | None, name: str) -> bool:
        kinds = [kind] if kind else list(KINDS)
        return any(name in manager.available(k) for k in kinds)

    def walk(node: Any, path: str) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                key = f"{path}.{k}" if path else str(k)
                if k in own:
                    if not isinstance(v, str) or v not in own[k]:
                        problems.append(
                            f"{key}={v!r} (a {k} that sa-moe's own configs do not name)"
                        )
                elif k == "_plugin_":
                    kind = _plugin_kind(path)
                    if not isinstance(v, str) or not registered(kind, v):
                        problems.append(
                            f"{key}={v!r} (no registered {kind or 'plugin'} of that name; "
                            "`sa-moe plugins` lists them)"
                        )
                else:
                    walk(v, key)
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, f"{path}[{i}]")
        elif isinstance(node, str) and "${" in node:
            if not _EXPERT_INTERPOLATION.fullmatch(node):
                problems.append(f"{path}={node!r} (an interpolation; only ${{expert:...}} is data)")

    walk(config, "")
    if problems:
        raise UntrustedCheckpointError(
            f"{where}: {CONFIG_FILE} is refused: {'; '.join(problems)}. A checkpoint's config is "
            "read as data and may only name what sa-moe's configs and registered plugins build; "
            "use a checkpoint written by sa-moe train / sa-moe export, or install the plugin"
        )
    return config


def read_config(path: Path, where: str) -> dict[str, Any]:
    """``path/config.yaml`` parsed with ``yaml.safe_load`` and checked (``check_config_data``)."""
    f = Path(path) / CONFIG_FILE
    if not f.is_file():
        raise CorruptCheckpointError(
            f"{where}: {f} is missing; a checkpoint carries the config it was trained with"
        )
    try:
        doc = yaml.safe_load(f.read_text())
    except yaml.YAMLError as exc:
        raise UntrustedCheckpointError(
            f"{where}: {CONFIG_FILE} is not plain YAML data ({str(exc).splitlines()[0]}); "
            "tags and objects are refused"
        ) from None
    return check_config_data(doc, where)


# ---------------------------------------------------------------------------- finding one
def _inside(path: Path, root: Path) -> bool:
    try:
        path.resolve().relative_to(root.resolve())
        return True
    except ValueError:
        return False


def _check_dcp(path: Path, where: str, out: Path | None, trust: bool) -> None:
    if not trust:
        raise UntrustedCheckpointError(
            f"{where}: {path} is a distributed (DCP) checkpoint, whose {DCP_METADATA} is pickled "
            "(loading it can run code); DCP checkpoints are local resume state: pass "
            "train.trust_dcp=true for one this run's own out= holds, or export it first "
            "(sa-moe export) and load the export"
        )
    if out is not None and not _inside(path, out):
        raise UntrustedCheckpointError(
            f"{where}: {path} is a distributed (DCP) checkpoint outside this run's out={out}; "
            "train.trust_dcp=true loads one only from inside the run's own out (pass that out=, "
            "or export the checkpoint and load the export)"
        )


def _step_dir(given: Path, where: str) -> Path:
    """The step directory a training ``out`` (or its ``checkpoints/``) points to."""
    from sa_moe.train.checkpoint import CHECKPOINTS, LAST, checkpoint_steps

    root = given / CHECKPOINTS if (given / CHECKPOINTS).is_dir() else given
    steps = checkpoint_steps(root)
    last = root / LAST
    if last.is_file():
        name = last.read_text().strip()
        if not (root / name).is_dir():
            raise CorruptCheckpointError(
                f"{where}: {last} names step {name!r}, which is not there; pass one of "
                f"{[str(root / str(s)) for s in steps] or 'its step directories'}"
            )
        return root / name
    if not steps:
        raise CheckpointLoadError(
            f"{where}: {given} holds no checkpoint (no {EXPORT_FILE}, no checkpoints/<step>); "
            "give a training out, one of its checkpoints/<step> directories or an export"
        )
    return root / str(steps[0])


def open_checkpoint(
    path: str | Path,
    *,
    out: str | Path | None = None,
    trust_dcp: bool = False,
    where: str | None = None,
) -> CheckpointRef:
    """Find and check the checkpoint at ``path`` (a training out, a step directory, an export
    or a DCP directory); nothing is loaded yet. ``out``: the run's own output directory (a DCP
    directory must lie inside it); ``trust_dcp``: ``train.trust_dcp``."""
    from sa_moe.train.checkpoint import FORMAT, MANIFEST, verify

    given = Path(str(path)).expanduser()
    where = where or f"checkpoint={path}"
    if not given.exists():
        raise CheckpointLoadError(
            f"{where}: no such directory; give a training out, a checkpoints/<step> directory "
            "or an export (or checkpoint=auto|none)"
        )
    if not given.is_dir():
        raise CheckpointLoadError(f"{where}: {given} is a file; give a checkpoint directory")
    if (given / EXPORT_FILE).is_file():
        doc = _read_json(given / EXPORT_FILE, where)
        if doc.get("format") != EXPORT_FORMAT:
            raise CheckpointLoadError(
                f"{where}: {EXPORT_FILE} has format {doc.get('format')!r}, this sa-moe reads "
                f"{EXPORT_FORMAT!r}; export the checkpoint again with this version"
            )
        problems = file_problems(given, doc.get("files") or {})
        if problems:
            raise CorruptCheckpointError(
                f"{where}: the export does not match its {EXPORT_FILE}: {'; '.join(problems)}; "
                "it is truncated or corrupt: export it again (sa-moe export CKPT out=DIR)"
            )
        config = read_config(given, where)
        return CheckpointRef(given, "export", config, doc.get("step"), doc, str(path))
    step = given
    if not any((given / f).is_file() for f in (MANIFEST, "state.json", "model.safetensors")):
        if not (given / DCP_METADATA).is_file():
            step = _step_dir(given, where)
    if (step / DCP_METADATA).is_file():
        _check_dcp(step, where, None if out is None else Path(str(out)), trust_dcp)
        cfg_dir = step if (step / CONFIG_FILE).is_file() else step.parent.parent
        config = read_config(cfg_dir, where)
        digits = step.name if step.name.isdigit() else None
        return CheckpointRef(step, "dcp", config, int(digits) if digits else None, {}, str(path))
    problems = verify(step)
    if problems:
        from sa_moe.train.checkpoint import checkpoint_steps

        older = [s for s in checkpoint_steps(step.parent) if str(s) != step.name]
        valid = next(
            (step.parent / str(s) for s in older if not verify(step.parent / str(s))), None
        )
        raise CorruptCheckpointError(
            f"{where}: {step} does not match its {MANIFEST}: {'; '.join(problems)}; it is "
            "truncated or corrupt and is not loaded"
            + (f": pass checkpoint={valid} (the newest one that verifies)" if valid else "")
        )
    manifest = _read_json(step / MANIFEST, where)
    if manifest.get("format") != FORMAT:
        raise CheckpointLoadError(f"{where}: {MANIFEST} has format {manifest.get('format')!r}")
    config = read_config(step, where)
    return CheckpointRef(step, "train", config, int(manifest["step"]), manifest, str(path))


def shipped_checkpoint(experiment: str | None, size: str | None) -> Path | None:
    """The export that ships for ``experiment`` at ``size`` (None: none ships)."""
    from sa_moe.assets import assets_root

    if not experiment or not size:
        return None
    d = assets_root() / SHIPPED / f"{experiment}-{size}"
    return d if (d / EXPORT_FILE).is_file() else None


def _plain(cfg: DictConfig | Mapping[str, Any]) -> dict[str, Any]:
    if isinstance(cfg, DictConfig):
        from sa_moe.train.checkpoint import resolved_config

        return resolved_config(cfg)
    return dict(cfg)


def _vocabulary(config: Mapping[str, Any]) -> dict[str, Any]:
    """What fixes the experts' vocabularies: ``vocab``, ``tokenizers``, each expert's base
    vocabulary size and the layout (its special tokens)."""
    size = config.get("size") or {}
    models = size.get("models") or {}
    experts = config.get("experts") or {}
    return {
        "vocab": config.get("vocab"),
        "tokenizers": config.get("tokenizers"),
        "vocab_size": {
            n: (models.get(str((e or {}).get("source"))) or {}).get("vocab_size")
            for n, e in experts.items()
        },
        "layout": (config.get("layout") or {}).get("name"),
    }


def check_matches(ref: CheckpointRef, cfg: DictConfig | Mapping[str, Any]) -> None:
    """``CheckpointMismatchError`` when ``ref`` is of another experiment, size or vocabulary
    than the run's ``cfg`` (naming both sides). An experiment-less ``cfg`` takes the
    checkpoint's."""
    mine = _plain(cfg)
    where = f"checkpoint={ref.given or ref.path}"
    name = mine.get("name")
    if name is not None and name != ref.experiment:
        raise CheckpointMismatchError(
            f"{where} is a checkpoint of experiment {ref.experiment!r}, this run is experiment "
            f"{name!r}; pass experiment={ref.experiment}, or a checkpoint of {name}"
        )
    size = (mine.get("size") or {}).get("name")
    if name is not None and size != ref.size:
        raise CheckpointMismatchError(
            f"{where} was trained at size={ref.size}, this run is size={size}; pass "
            f"size={ref.size}, or a checkpoint of size {size}"
        )
    if name is None:
        return
    from sa_moe.train.checkpoint import config_differences

    diffs = config_differences(_vocabulary(ref.config), _vocabulary(mine))
    if diffs:
        raise CheckpointMismatchError(
            f"{where}: its vocabulary differs from this run's in {'; '.join(diffs)} "
            "(checkpoint -> run); run with the vocab, tokenizers and layout it was trained with"
        )


def resolve_checkpoint(
    cfg: DictConfig, notice: Callable[[str], None] | None = None
) -> CheckpointRef | None:
    """``cfg.checkpoint`` (``auto``, ``none`` or a directory) as a checked ``CheckpointRef``
    matching ``cfg`` (None: the untrained model; ``auto`` says so through ``notice``)."""
    given = cfg.get("checkpoint", "auto")
    given = "auto" if given is None else str(given)
    if given == "none":
        return None
    if given == "auto":
        size = (cfg.get("size") or {}).get("name")
        shipped = shipped_checkpoint(cfg.get("name"), size)
        if shipped is None:
            if notice is not None:
                notice(
                    f"checkpoint=auto: no trained checkpoint ships for {cfg.get('name')} at "
                    f"size={size}; running the untrained model (checkpoint=DIR loads one)"
                )
            return None
        given = str(shipped)
    train = cfg.get("train") or {}
    out = cfg.get("out") or (cfg.get("run") or {}).get("out_dir")
    ref = open_checkpoint(given, out=out, trust_dcp=bool(train.get("trust_dcp", False)))
    check_matches(ref, cfg)
    if notice is not None and ref.kind != "export":
        for msg in _base_paths_differ(ref, cfg):
            notice(msg)
    return ref


def _base_paths_differ(ref: CheckpointRef, cfg: DictConfig) -> list[str]:
    """Notices for experts whose frozen base loads from another ``paths.<source>`` than the
    checkpoint was trained on (a training checkpoint holds only what trained)."""
    if ref.size != "paper":
        return []
    theirs, mine = ref.config.get("paths") or {}, _plain(cfg.get("paths") or {})
    out = []
    for name, node in (ref.config.get("experts") or {}).items():
        source = (node or {}).get("source")
        if source and theirs.get(source) != mine.get(source):
            out.append(
                f"checkpoint={ref.given}: expert {name!r} was trained on paths.{source}="
                f"{theirs.get(source)}, this run loads {mine.get(source)}; its frozen base must "
                "be the same weights (an export holds them all)"
            )
    return out


# ---------------------------------------------------------------------------- loading
@dataclass
class LoadedWeights:
    """What ``load_checkpoint`` put into a system: tensors per owner, LoRA injected into."""

    ref: CheckpointRef
    tensors: dict[str, int] = field(default_factory=dict)
    lora: list[str] = field(default_factory=list)
    #: the checkpoint's trained voice, not loaded: this run speaks with another speech_output
    voice_skipped: bool = False

    def add(self, other: LoadedWeights) -> None:
        """Count ``other`` (a link of the same load) in: its tensors, LoRA, skipped voice."""
        self.lora += [n for n in other.lora if n not in self.lora]
        for owner, n in other.tensors.items():
            self.tensors[owner] = self.tensors.get(owner, 0) + n
        self.voice_skipped |= other.voice_skipped

    @property
    def count(self) -> int:
        return sum(self.tensors.values())


def _mismatch(where: str, name: str, theirs: tuple, ours: tuple, vocab: bool) -> Exception:
    if vocab:
        return CheckpointMismatchError(
            f"{where}: {name} has {theirs[0]} vocabulary rows in the checkpoint, {ours[0]} in "
            "this run; the vocabulary differs: run with the tokenizers and layout it was "
            "trained with"
        )
    return CheckpointMismatchError(
        f"{where}: {name} is {theirs} in the checkpoint and {ours} in this run; the model "
        "differs: run with the experiment and size it was trained with"
    )


def _inject_lora(system: System, ref: CheckpointRef, names: Collection[str], where: str) -> list:
    from sa_moe.model.lora import apply_lora_config, has_lora

    done = []
    for ename, expert in system.experts.items():
        if not any(n.startswith(f"experts.{ename}.") and "lora_" in n for n in names):
            continue
        if has_lora(expert):
            continue
        node = ((ref.config.get("experts") or {}).get(ename) or {}).get("lora")
        if not node:
            raise CheckpointMismatchError(
                f"{where}: it holds LoRA tensors of expert {ename!r} but its config has no "
                f"experts.{ename}.lora node; the checkpoint is inconsistent"
            )
        was_training = expert.training
        apply_lora_config(expert, node, where=f"{where}: experts.{ename}.lora")
        expert.train(was_training)  # new LoRA dropouts start in train mode; keep the expert's
        done.append(ename)
    return done


def init_chain(ref: CheckpointRef, where: str) -> list[CheckpointRef]:
    """The checkpoints ``ref`` was started from (``sa_moe.train.checkpoint.init_paths``: its
    config's ``train.init`` chain), the first one first; an export holds its chain already."""
    from sa_moe.train.checkpoint import CheckpointError, init_paths

    if ref.kind == "export":
        return []
    try:
        paths = init_paths(ref.path, ref.config)
    except CheckpointError as exc:
        raise CheckpointLoadError(f"{where}: {exc}") from None
    return [open_checkpoint(p, where=f"{where} (its train.init {p})") for p in paths]


def _load_train(system: System, ref: CheckpointRef, where: str) -> LoadedWeights:
    """The weights of ``ref``'s ``train.init`` chain (first one first), then its own."""
    loaded = LoadedWeights(ref)
    for init in init_chain(ref, where):  # each link's own tensors (the chain is whole here)
        loaded.add(_load_own(system, init, f"{where} (its train.init {init.path})"))
    loaded.add(_load_own(system, ref, where))
    return loaded


def _voice_of(system: System) -> str | None:
    """The plugin name of the system's speech output (None: it has none)."""
    so = getattr(system, "speech_output", None)
    if so is None:
        return None
    node = (getattr(system, "cfg", None) or {}).get("speech_output") or {}
    return str(node.get("_plugin_")) if node else type(so).__name__


def _skips_voice(system: System, ref: CheckpointRef) -> bool:
    """Whether ``ref`` holds a voice that this system does not speak with (``speech_output=``
    chose another, or none): its speech-output tensors are then left out, not an error."""
    theirs = (ref.config.get("speech_output") or {}).get("_plugin_")
    return theirs is not None and _voice_of(system) != str(theirs)


def _load_own(system: System, ref: CheckpointRef, where: str) -> LoadedWeights:
    from sa_moe.train.params import collect_parameters

    if ref.kind == "dcp":
        names, read = _dcp_reader(ref.path)
    else:
        with safe_open(str(ref.path / "model.safetensors"), "pt") as f:
            names = list(f.keys())
        read = None
    skip_voice = _skips_voice(system, ref) and any(n.startswith("speech_output.") for n in names)
    if skip_voice:
        names = [n for n in names if not n.startswith("speech_output.")]
    loaded = LoadedWeights(ref, lora=_inject_lora(system, ref, names, where))
    loaded.voice_skipped = skip_voice
    trainable = list((ref.config.get("train") or {}).get("trainable") or ())
    by_name = {tp.name: tp for tp in collect_parameters(system, trainable)}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise CheckpointMismatchError(
            f"{where}: {len(unknown)} of its tensors are not in this run's system (e.g. "
            f"{unknown[:3]}); the model differs: run with the experiment it was trained as"
        )
    weights = read(by_name) if read else load_file(str(ref.path / "model.safetensors"))
    if skip_voice:
        weights = {n: t for n, t in weights.items() if not n.startswith("speech_output.")}
    rows = {}
    if (ref.path / "state.json").is_file():
        rows = _read_json(ref.path / "state.json", where).get("rows", {})
    with torch.no_grad():
        for name, t in weights.items():
            tp = by_name[name]
            p = tp.param
            vocab = tp.kind in ("embeddings", "new_token_rows")
            if name in rows:
                r = torch.tensor(rows[name], dtype=torch.long)
                if len(r) and (int(r.max()) >= p.shape[0] or t.shape[1:] != p.shape[1:]):
                    raise _mismatch(where, name, tuple(t.shape), tuple(p.shape), vocab)
                p[r.to(p.device)] = t.to(p.device, p.dtype)
            elif tuple(t.shape) != tuple(p.shape):
                raise _mismatch(where, name, tuple(t.shape), tuple(p.shape), vocab)
            else:
                p.copy_(t.to(p.device, p.dtype))
            loaded.tensors[tp.owner] = loaded.tensors.get(tp.owner, 0) + 1
    return loaded


def _dcp_reader(path: Path) -> tuple[list[str], Callable[[Mapping[str, Any]], dict]]:
    """(parameter names, read) of a trusted DCP directory whose keys are parameter names
    (``TrainParam.name``, optionally under ``model.``). Unpickles its metadata."""
    import torch.distributed.checkpoint as dcp

    reader = dcp.FileSystemReader(str(path))
    keys = list(reader.read_metadata().state_dict_metadata)
    strip = {k: k[len("model.") :] if k.startswith("model.") else k for k in keys}
    names = [n for n in strip.values() if not n.startswith("optim")]

    def read(by_name: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        want = {k: torch.empty_like(by_name[n].value()) for k, n in strip.items() if n in by_name}
        dcp.load(want, storage_reader=dcp.FileSystemReader(str(path)))
        return {strip[k]: v for k, v in want.items()}

    return names, read


def export_tensors(path: Path) -> dict[str, torch.Tensor]:
    """Every tensor of a ``save_pretrained`` directory (one ``model.safetensors`` or the shards
    of ``model.safetensors.index.json``)."""
    index = path / "model.safetensors.index.json"
    files = (
        sorted(set(json.loads(index.read_text())["weight_map"].values()))
        if index.is_file()
        else ["model.safetensors"]
    )
    out: dict[str, torch.Tensor] = {}
    for name in files:
        out.update(load_file(str(path / name)))
    return out


def _copy_into(
    module: torch.nn.Module,
    tensors: Mapping[str, torch.Tensor],
    where: str,
    what: str,
    skip: Collection[str] = (),
) -> int:
    """Copy ``tensors`` into ``module``'s state (by state-dict name); a missing, extra or
    reshaped tensor is an error. Returns how many were copied. ``skip``: prefixes of
    sub-modules another part owns."""
    state = module.state_dict(keep_vars=True)
    own = {k: v for k, v in state.items() if not any(k.startswith(s + ".") for s in skip)}
    extra = sorted(set(tensors) - set(own))
    shared = {id(v) for k, v in own.items() if k in tensors}
    missing = sorted(k for k in set(own) - set(tensors) if id(own[k]) not in shared)
    if extra or missing:
        raise CheckpointMismatchError(
            f"{where}: {what} differs from this run's: not in the checkpoint {missing[:3]}, "
            f"not in this run {extra[:3]}; the model differs: run with the experiment and size "
            "it was exported from"
        )
    vocab_names = ("embed_tokens.weight", "lm_head.weight")
    with torch.no_grad():
        for k, t in tensors.items():
            p = own[k]
            if tuple(t.shape) != tuple(p.shape):
                raise _mismatch(
                    where, f"{what} {k}", tuple(t.shape), tuple(p.shape), k.endswith(vocab_names)
                )
            p.copy_(t.to(p.device, p.dtype))
    return len(tensors)


def part_module(system: System, prefix: str) -> torch.nn.Module | None:
    """The part of ``system`` at ``prefix`` (``encoders.<name>``, ``modalities.<name>``,
    ``speech_output``)."""
    group, _, name = prefix.partition(".")
    if group == "speech_output":
        return system.speech_output
    return (getattr(system, group, None) or {}).get(name)


def _load_export(system: System, ref: CheckpointRef, where: str) -> LoadedWeights:
    from sa_moe.model.lora import has_lora

    loaded = LoadedWeights(ref)
    doc = ref.manifest
    theirs, ours = list(doc.get("experts") or {}), list(system.experts)
    if theirs != ours:
        raise CheckpointMismatchError(
            f"{where}: the export holds experts {theirs}, this run's system {ours}; run with "
            f"the experiment it was exported from ({ref.experiment})"
        )
    for ename, meta in doc["experts"].items():
        expert = system.experts[ename]
        if has_lora(expert):
            raise CheckpointLoadError(
                f"{where}: expert {ename!r} of this system has LoRA injected; an export is "
                "merged: load it into a system built without LoRA"
            )
        if meta.get("vocab_size") != expert.vocab_size:
            raise CheckpointMismatchError(
                f"{where}: expert {ename!r} has {meta.get('vocab_size')} vocabulary rows in the "
                f"export, {expert.vocab_size} in this run; the vocabulary differs: run with the "
                "tokenizers and layout it was trained with"
            )
        tensors = export_tensors(ref.path / meta["dir"])
        loaded.tensors[ename] = _copy_into(expert.hf_model, tensors, where, f"expert {ename!r}")
    for prefix, meta in (doc.get("parts") or {}).items():
        if prefix == "speech_output" and _skips_voice(system, ref):
            loaded.voice_skipped = True
            continue
        module = part_module(system, prefix)
        if module is None:
            raise CheckpointMismatchError(
                f"{where}: the export holds part {prefix!r}, which this run's system does not "
                f"build; run with the experiment it was exported from ({ref.experiment})"
            )
        tensors = load_file(str(ref.path / meta["file"]))
        loaded.tensors[prefix] = _copy_into(
            module, tensors, where, f"part {prefix!r}", skip=meta.get("skip") or ()
        )
    return loaded


def load_checkpoint(system: System, ref: CheckpointRef | str | Path) -> LoadedWeights:
    """Put the weights of ``ref`` (or the checkpoint at that path) into ``system``, built from a
    config of the same experiment, size and vocabulary; returns what was loaded."""
    if not isinstance(ref, CheckpointRef):
        ref = open_checkpoint(ref)
    where = f"checkpoint={ref.given or ref.path}"
    if ref.kind == "export":
        return _load_export(system, ref, where)
    return _load_train(system, ref, where)


def trained_voice(ref: CheckpointRef) -> bool:
    """Whether ``ref`` (or the run it extends) trained its ``speech_output``: a stage-3 run, or
    an export of one (its config's ``train.trainable`` names a synthesizer kind)."""
    kinds = set((ref.config.get("train") or {}).get("trainable") or ())
    return bool(kinds & {"synthesizer", "synthesizer_connector"})


def with_checkpoint_voice(
    cfg: DictConfig, ref: CheckpointRef, say: Callable[[str], None] | None = None
) -> DictConfig:
    """``cfg`` with the checkpoint's ``speech_output`` node when ``cfg`` has none and the
    checkpoint trained one (stage 3): a trained model speaks with its own voice by default
    (``speech_output=espeak_cascade`` etc. on the command line still chooses another)."""
    node = ref.config.get("speech_output")
    if not node or cfg.get("speech_output") is not None or not trained_voice(ref):
        return cfg
    cfg = cfg.copy()
    with open_dict(cfg):
        cfg.speech_output = OmegaConf.create(node)
    if say is not None:
        say(
            f"checkpoint: {ref.label} speaks with its trained speech_output ({node.get('_plugin_')})"
        )
    return cfg


def build_with_checkpoint(
    cfg: DictConfig,
    ref: CheckpointRef | None,
    *,
    parts: Collection[str] | None = None,
    say: Callable[[str], None] | None = None,
) -> System:
    """``build(cfg, parts=parts)`` with the weights of ``ref`` (None: as built). Built under the
    checkpoint's seed, as its trainer built it (frozen random parts at tiny size match), leaving
    the global RNGs as they were."""
    from sa_moe.build import build

    if ref is None:
        return build(cfg, parts=parts)
    cfg = with_checkpoint_voice(cfg, ref, say)
    from sa_moe.train.data import kept_rng
    from sa_moe.train.loop import seed_everything

    with kept_rng():
        seed_everything(ref.seed)
        system = build(cfg, parts=parts)
    loaded = load_checkpoint(system, ref)
    if say is not None:
        lora = f", LoRA into {', '.join(loaded.lora)}" if loaded.lora else ""
        say(f"checkpoint: {ref.label}: {loaded.count} tensors{lora}")
        if loaded.voice_skipped:
            say(
                f"checkpoint: its trained voice is not loaded: this run speaks with "
                f"speech_output={_voice_of(system)} (leave speech_output= away for its own)"
            )
    return system


def system_from_checkpoint(
    ref: CheckpointRef | str | Path, *, parts: Collection[str] = MODEL_PARTS
) -> System:
    """The system of the checkpoint's own config (read as data), with its weights."""
    if not isinstance(ref, CheckpointRef):
        ref = open_checkpoint(ref)
    if tuple(parts) == MODEL_PARTS and ref.config.get("speech_output"):
        parts = (*parts, "voice")  # a stage-3 checkpoint's speech output is part of the model
    return build_with_checkpoint(OmegaConf.create(ref.config), ref, parts=parts)


__all__ = [
    "EXPORT_FILE",
    "EXPORT_FORMAT",
    "MODEL_PARTS",
    "PICKLE_SUFFIXES",
    "CheckpointLoadError",
    "CheckpointMismatchError",
    "CheckpointRef",
    "CorruptCheckpointError",
    "LoadedWeights",
    "UntrustedCheckpointError",
    "build_with_checkpoint",
    "with_checkpoint_voice",
    "check_config_data",
    "check_matches",
    "export_tensors",
    "file_problems",
    "init_chain",
    "load_checkpoint",
    "open_checkpoint",
    "own_config_values",
    "part_module",
    "read_config",
    "resolve_checkpoint",
    "sha256",
    "shipped_checkpoint",
    "system_from_checkpoint",
]
