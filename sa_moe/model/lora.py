"""LoRA per expert (through ``peft``) and the vocabulary of parameter kinds.

Every trainable parameter of a system has one kind; a training recipe's ``trainable:`` and
``frozen:`` lists name kinds from ``KINDS`` and nothing else (``check_kinds``):

Kinds of an expert (``EXPERT_KINDS``, set here by ``set_trainable``):

- ``base``: every weight of the expert's decoder that is none of the below;
- ``lora``: the LoRA adapter weights (``apply_lora`` / ``apply_lora_config``);
- ``embeddings``: the input embeddings and the LM head, all rows;
- ``new_token_rows``: only the rows of tokens added with ``Expert.add_special_tokens``
  (the layout's boundary tokens), trained through a gradient mask on the embeddings and head.

Kinds of the parts around the experts (``PART_KINDS``, set by ``sa_moe.train.params``):

- ``adapter``: a modality's connector into an expert (the speech front end's frame-concat MLP);
- ``encoder``: a streaming input encoder (the speech encoder);
- ``synthesizer_connector``: the speech output's connector from the expert's hidden states;
- ``synthesizer``: the speech output's synthesizer itself.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping
from typing import Any

import torch
from peft import LoraConfig, inject_adapter_in_model
from torch import nn

from sa_moe.errors import SaMoeError

from .expert import Expert

EXPERT_KINDS = ("base", "lora", "embeddings", "new_token_rows")
PART_KINDS = ("adapter", "encoder", "synthesizer_connector", "synthesizer")
#: the one vocabulary of parameter kinds (training recipes, parameter tables, checkpoints)
KINDS = EXPERT_KINDS + PART_KINDS
#: the keys of an expert config's ``lora:`` node
LORA_KEYS = ("rank", "alpha", "dropout", "target_modules")


class UnknownKindError(SaMoeError, ValueError):
    """A parameter kind outside ``KINDS`` (names it and lists the kinds)."""


class LoraConfigError(SaMoeError, ValueError):
    """An expert's ``lora:`` node that cannot configure LoRA."""


def check_kinds(kinds: Iterable[str], where: str = "kinds") -> list[str]:
    """``kinds`` as a list, or ``UnknownKindError`` naming every unknown one and ``KINDS``."""
    kinds = [str(k) for k in kinds]
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        close = {k: difflib.get_close_matches(k, KINDS, n=1, cutoff=0.6) for k in bad}
        hints = "".join(f" {k!r}: did you mean {c[0]!r}?" for k, c in close.items() if c)
        raise UnknownKindError(
            f"{where}: unknown parameter kind(s) {bad};{hints} the kinds are "
            f"{', '.join(KINDS)} (docs/training.md)"
        )
    return kinds


def apply_lora(
    expert: Expert,
    *,
    r: int = 16,
    alpha: float = 16,
    dropout: float = 0.0,
    target_modules: Iterable[str] = ("q_proj", "k_proj", "v_proj"),
    adapter_name: str = "default",
) -> Expert:
    """Inject LoRA adapters (B zero-initialised, so the output is unchanged) into ``expert``'s
    decoder layers in place. Paper: r=256, alpha=256, dropout 0.05 on q, k, v."""
    targets = list(target_modules)
    if hasattr(expert, "lora_target_modules"):  # logical targets -> this family's module names
        targets = expert.lora_target_modules(targets)
    cfg = LoraConfig(r=r, lora_alpha=alpha, lora_dropout=dropout, target_modules=targets)
    inject_adapter_in_model(cfg, expert.decoder, adapter_name=adapter_name)
    return expert


def apply_lora_config(expert: Expert, node: Mapping[str, Any], where: str = "lora") -> Expert:
    """``apply_lora`` from an expert config's ``lora:`` node (``rank``, ``alpha``, ``dropout``,
    ``target_modules``; rank and alpha required)."""
    node = dict(node)
    unknown = sorted(set(node) - set(LORA_KEYS))
    missing = [k for k in ("rank", "alpha") if node.get(k) is None]
    if unknown or missing:
        raise LoraConfigError(
            f"{where} (expert {expert.name!r}): "
            + (f"unknown key(s) {unknown}; " if unknown else "")
            + (f"missing {missing}; " if missing else "")
            + f"a lora node has {', '.join(LORA_KEYS)} (e.g. rank: 8, alpha: 8, dropout: 0.05, "
            "target_modules: [q_proj, k_proj, v_proj])"
        )
    rank, alpha = int(node["rank"]), float(node["alpha"])
    dropout = float(node.get("dropout") or 0.0)
    if rank < 1 or not 0.0 <= dropout < 1.0:
        raise LoraConfigError(
            f"{where} (expert {expert.name!r}): rank={rank}, dropout={dropout}; give rank >= 1 "
            "and 0 <= dropout < 1"
        )
    targets = list(node.get("target_modules") or ("q_proj", "k_proj", "v_proj"))
    return apply_lora(expert, r=rank, alpha=alpha, dropout=dropout, target_modules=targets)


def has_lora(expert: Expert) -> bool:
    """Whether LoRA adapters are injected into ``expert``."""
    return any("lora_" in n for n, _ in expert.named_parameters())


def parameter_kind(name: str, param: nn.Parameter, expert: Expert) -> str:
    """The kind (``EXPERT_KINDS`` but ``new_token_rows``) of one of ``expert``'s parameters,
    ``name`` as in ``expert.named_parameters()``."""
    return _kind(name, param, expert)


def new_token_rows(expert: Expert) -> torch.Tensor:
    """LongTensor [n]: the sorted vocabulary rows of the tokens added to ``expert``."""
    return torch.tensor(sorted(set(expert.added_tokens.values())), dtype=torch.long)


def _kind(name: str, param: nn.Parameter, expert: Expert) -> str:
    if "lora_" in name:
        return "lora"
    if param is expert.embed_tokens.weight or param is expert.lm_head.weight:
        return "embeddings"
    return "base"


def parameter_groups(model: nn.Module) -> dict[tuple[str, str], list[nn.Parameter]]:
    """{(expert name, kind): parameters}; ``model`` is an SAMoE or anything with ``.experts``."""
    groups: dict[tuple[str, str], list[nn.Parameter]] = {}
    for expert in model.experts:
        seen: set[int] = set()
        for name, p in expert.named_parameters():
            if id(p) in seen:
                continue
            seen.add(id(p))
            groups.setdefault((expert.name, _kind(name, p, expert)), []).append(p)
    return groups


def _row_mask_hook(rows: torch.Tensor):
    def hook(grad: torch.Tensor) -> torch.Tensor:
        keep = torch.zeros(grad.shape[0], 1, dtype=grad.dtype, device=grad.device)
        keep[rows] = 1
        return grad * keep

    return hook


def set_trainable(model: nn.Module, spec: Mapping[str, Iterable[str]]) -> int:
    """Freeze everything, then unfreeze ``spec[expert_name]`` kinds; returns #trainable params.

    Example (stage 2): ``{"speech": ["lora"], "action": ["lora"]}``. Experts not in ``spec``
    stay frozen. ``new_token_rows`` trains only the added vocabulary rows of the embeddings/head.
    Kinds of the parts around the experts (``PART_KINDS``: adapter, encoder, ...) are accepted
    and left alone here (``sa_moe.train.params`` sets them); a kind outside ``KINDS`` is an
    ``UnknownKindError``.
    """
    names = {e.name for e in model.experts}
    for key, kinds in spec.items():
        if key not in names:
            raise KeyError(f"set_trainable: no expert {key!r}; experts: {sorted(names)}")
        check_kinds(kinds, f"set_trainable({key!r})")
    for expert in model.experts:
        for h in getattr(expert, "_row_hooks", []):
            h.remove()
        expert._row_hooks = []
    for p in model.parameters():
        p.requires_grad_(False)
    groups = parameter_groups(model)
    for expert in model.experts:
        kinds = set(spec.get(expert.name, ()))
        for kind in kinds - {"new_token_rows"}:
            for p in groups.get((expert.name, kind), []):
                p.requires_grad_(True)
        if "new_token_rows" in kinds and "embeddings" not in kinds:
            rows = new_token_rows(expert)
            for p in {
                id(w): w for w in (expert.embed_tokens.weight, expert.lm_head.weight)
            }.values():
                p.requires_grad_(True)
                expert._row_hooks.append(p.register_hook(_row_mask_hook(rows.to(p.device))))
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
