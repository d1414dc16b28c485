"""Parameter groups: every parameter of a system by owner and kind, what trains, the table.

Owners are the experts (``speech``, ``action``) and the parts around them: ``encoder:<name>``
(``system.encoders``), ``modality:<name>`` (a modality that is an ``nn.Module``) and
``speech_output``. Kinds are ``sa_moe.model.lora.KINDS``. How a part's parameters get their kind,
with no part known by name:

- a module with a ``parameter_kinds()`` method (``{parameter name: kind}``) says so itself;
- an encoder that wraps another encoder of ``system.encoders`` (the speech front end wraps the
  speech encoder) is a front end: its own parameters (the connector) are ``adapter``; a plain
  encoder's are ``encoder``; a modality's own are ``adapter``;
- the speech output's ``connector`` submodule is ``synthesizer_connector``, the rest
  ``synthesizer``.

A parameter reached through several owners counts once, under the first (plain encoders before
front ends). An encoder that is frozen is also told so (``freeze_encoder(True)``, the front end's
switch that stops its gradients and keeps it in eval mode); a trainable one ``freeze_encoder(False)``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from omegaconf import DictConfig, OmegaConf
from rich.table import Table
from torch import nn

from sa_moe.model.lora import (
    EXPERT_KINDS,
    KINDS,
    apply_lora_config,
    has_lora,
    new_token_rows,
    parameter_kind,
    set_trainable,
)
from sa_moe.train.recipe import Recipe, TrainConfigError

if TYPE_CHECKING:
    from sa_moe.build import System


@dataclass
class TrainParam:
    """One parameter: its unique ``name`` (``experts.speech.hf_model...``, ``encoders.speech...``),
    ``owner``, ``kind`` and, for ``new_token_rows``, the ``rows`` [n] that train (the rest of the
    matrix stays as built; checkpoints hold only those rows)."""

    name: str
    owner: str
    kind: str
    param: nn.Parameter
    rows: torch.Tensor | None = None

    @property
    def trained_numel(self) -> int:
        """Values that train: ``len(rows) * row size`` for row-masked ones, else all."""
        if self.rows is None:
            return self.param.numel()
        return int(self.rows.numel()) * int(self.param[0].numel())

    def value(self) -> torch.Tensor:
        """What a checkpoint holds of it: the tensor, or its trained rows."""
        t = self.param.detach()
        return t if self.rows is None else t[self.rows.to(t.device)]


def apply_lora_from_config(system: System, cfg: DictConfig, recipe: Recipe) -> list[str]:
    """Inject LoRA into every expert whose config has a ``lora:`` node, when the recipe names
    ``lora`` (trainable or frozen); returns the experts that got it. An expert without a node
    is an error when LoRA trains."""
    if "lora" not in recipe.trainable and "lora" not in recipe.frozen:
        return []
    done = []
    for name, expert in system.experts.items():
        node = (cfg.get("experts") or {}).get(name)
        lora = node.get("lora") if node is not None else None
        if lora is None:
            if "lora" in recipe.trainable:
                raise TrainConfigError(
                    f"train.trainable names lora but expert {name!r} has no `lora:` node in its "
                    "config (experts.<name>.lora: {rank, alpha, dropout, target_modules}); add "
                    "one or drop lora from train.trainable"
                )
            continue
        if has_lora(expert):
            continue
        plain = OmegaConf.to_container(lora, resolve=True) if isinstance(lora, DictConfig) else lora
        apply_lora_config(expert, plain, where=f"experts.{name}.lora")
        done.append(name)
    return done


def _own_kinds(module: nn.Module, default: str | None) -> dict[str, str]:
    """{parameter name in ``module``: kind} for one part."""
    declared = getattr(module, "parameter_kinds", None)
    if callable(declared):
        kinds = dict(declared())
        bad = sorted(set(kinds.values()) - set(KINDS))
        if bad:
            raise TrainConfigError(
                f"{type(module).__name__}.parameter_kinds() names kind(s) {bad}; kinds are "
                f"{', '.join(KINDS)}"
            )
        return kinds
    out = {}
    for n, _ in module.named_parameters():
        if default is None:  # the speech output
            out[n] = "synthesizer_connector" if n.split(".")[0] == "connector" else "synthesizer"
        else:
            out[n] = default
    return out


def _parts(system: System) -> list[tuple[str, str, nn.Module, str | None]]:
    """(owner, name prefix, module, default kind) of every part, plain encoders first."""
    encoders = {n: m for n, m in system.encoders.items() if isinstance(m, nn.Module)}
    ids = {id(m) for m in encoders.values()}
    plain, wrappers = [], []
    for n, m in encoders.items():
        wraps = any(id(sub) in ids for sub in m.modules() if sub is not m)
        (wrappers if wraps else plain).append(
            (f"encoder:{n}", f"encoders.{n}", m, "adapter" if wraps else "encoder")
        )
    out = plain + wrappers
    for n, m in system.modalities.items():
        if isinstance(m, nn.Module):
            out.append((f"modality:{n}", f"modalities.{n}", m, "adapter"))
    if isinstance(system.speech_output, nn.Module):
        out.append(("speech_output", "speech_output", system.speech_output, None))
    return out


def collect_parameters(system: System, trainable: Iterable[str] = ()) -> list[TrainParam]:
    """Every parameter of ``system`` once, with owner and kind. With ``new_token_rows`` in
    ``trainable`` (and ``embeddings`` not), each expert's embedding and head matrices are kind
    ``new_token_rows`` with their added ``rows``; otherwise they are ``embeddings``."""
    trainable = set(trainable)
    rows_only = "new_token_rows" in trainable and "embeddings" not in trainable
    seen: set[int] = set()
    out: list[TrainParam] = []
    for ename, expert in system.experts.items():
        rows = new_token_rows(expert)
        for n, p in expert.named_parameters():
            if id(p) in seen:
                continue
            seen.add(id(p))
            kind = parameter_kind(n, p, expert)
            if kind == "embeddings" and rows_only and len(rows):
                out.append(TrainParam(f"experts.{ename}.{n}", ename, "new_token_rows", p, rows))
                continue
            out.append(TrainParam(f"experts.{ename}.{n}", ename, kind, p))
    for owner, prefix, module, default in _parts(system):
        kinds = _own_kinds(module, default)
        for n, p in module.named_parameters():
            if id(p) in seen:
                continue
            seen.add(id(p))
            out.append(
                TrainParam(f"{prefix}.{n}", owner, kinds.get(n, default or "synthesizer"), p)
            )
    return out


def set_trainable_kinds(system: System, recipe: Recipe) -> list[TrainParam]:
    """Freeze everything, then train the recipe's kinds; returns the trainable parameters (in a
    fixed order: the optimiser's and the checkpoint's). Nothing to train is an error."""
    kinds = set(recipe.trainable)
    for module in system.encoders.values():
        freeze = getattr(module, "freeze_encoder", None)
        if callable(freeze):
            freeze("encoder" not in kinds)
    expert_kinds = [k for k in recipe.trainable if k in EXPERT_KINDS]
    set_trainable(system.model, {e: expert_kinds for e in system.model.names})
    params = collect_parameters(system, kinds)
    for tp in params:
        if tp.owner in system.experts:
            continue  # set_trainable did (with the row mask of new_token_rows)
        tp.param.requires_grad_(tp.kind in kinds)
    train = [tp for tp in params if tp.kind in kinds]
    if not train:
        present = sorted({tp.kind for tp in params})
        raise TrainConfigError(
            f"train.trainable={list(recipe.trainable)} selects no parameter of this system (its "
            f"kinds: {', '.join(present)}); "
            + (
                "the synthesizer kinds need a trainable speech output (add speech_output=embedded); "
                if kinds & {"synthesizer", "synthesizer_connector"}
                else ""
            )
            + "name kinds the system has"
        )
    for tp in train:
        tp.param.requires_grad_(True)
    return train


def absent_kinds(params: Sequence[TrainParam], kinds: Iterable[str]) -> list[str]:
    """The ``kinds`` no parameter has (told as a notice: e.g. ``adapter`` without speech)."""
    have = {tp.kind for tp in params}
    return [k for k in kinds if k not in have]


def parameter_table(params: Sequence[TrainParam], trainable: Iterable[str]) -> Table:
    """A rich table: parameter count per owner and kind, trainable or frozen, with totals."""
    trainable = set(trainable)
    rows: dict[tuple[str, str], list[int]] = {}
    for tp in params:
        key = (tp.owner, tp.kind)
        r = rows.setdefault(key, [0, 0])
        r[0] += 1
        if tp.rows is not None:  # the matrix: its trained rows, and the rest as embeddings
            r[1] += tp.trained_numel
            rest = rows.setdefault((tp.owner, "embeddings"), [0, 0])
            rest[0] += 0
            rest[1] += tp.param.numel() - tp.trained_numel
        else:
            r[1] += tp.param.numel()
    table = Table(title="parameters per expert and kind")
    for col in ("owner", "kind", "tensors", "params", "status"):
        table.add_column(col, justify="right" if col in ("tensors", "params") else "left")
    total = {"trainable": 0, "frozen": 0}
    for (owner, kind), (n, count) in rows.items():
        status = "trainable" if kind in trainable else "frozen"
        total[status] += count
        table.add_row(owner, kind, str(n) if n else "-", f"{count:,}", status)
    table.add_section()
    table.add_row("all", "", "", f"{total['trainable']:,}", "trainable")
    table.add_row("all", "", "", f"{total['frozen']:,}", "frozen")
    return table


def optimizer_groups(params: Sequence[TrainParam], weight_decay: float) -> list[dict[str, Any]]:
    """AdamW groups: weight decay on matrices, none on vectors (norms, biases) and on the
    row-masked ``new_token_rows`` matrices (decay would move their frozen rows)."""
    decay = [tp for tp in params if tp.param.dim() >= 2 and tp.rows is None]
    rest = [tp for tp in params if not (tp.param.dim() >= 2 and tp.rows is None)]
    groups = []
    for members, wd in ((decay, weight_decay), (rest, 0.0)):
        if members:
            groups.append(
                {
                    "params": [tp.param for tp in members],
                    "names": [tp.name for tp in members],
                    "weight_decay": wd,
                }
            )
    return groups


def trainable_modules(system: System) -> list[nn.Module]:
    """The modules to put in train mode: the model and every part that is a module."""
    return [system.model, *(m for _, _, m, _ in _parts(system))]


__all__ = [
    "TrainParam",
    "absent_kinds",
    "apply_lora_from_config",
    "collect_parameters",
    "optimizer_groups",
    "parameter_table",
    "set_trainable_kinds",
    "trainable_modules",
]
