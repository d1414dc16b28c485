"""LoRA per expert (through ``peft``) and parameter groups by expert and kind.

Kinds: ``lora`` (adapter weights), ``embeddings`` (input embeddings and LM head, all rows),
``new_token_rows`` (only the rows of tokens added with ``Expert.add_special_tokens``; trained
through a gradient mask), ``base`` (every other weight of the expert).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import torch
from peft import LoraConfig, inject_adapter_in_model
from torch import nn

from .expert import Expert

KINDS = ("base", "lora", "embeddings", "new_token_rows")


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
    cfg = LoraConfig(
        r=r, lora_alpha=alpha, lora_dropout=dropout, target_modules=list(target_modules)
    )
    inject_adapter_in_model(cfg, expert.decoder, adapter_name=adapter_name)
    return expert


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
    """
    names = {e.name for e in model.experts}
    for key, kinds in spec.items():
        if key not in names:
            raise KeyError(f"set_trainable: no expert {key!r}; experts: {sorted(names)}")
        bad = set(kinds) - set(KINDS)
        if bad:
            raise ValueError(f"set_trainable: unknown kinds {sorted(bad)}; kinds are {KINDS}")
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
            rows = torch.tensor(sorted(set(expert.added_tokens.values())), dtype=torch.long)
            for p in {
                id(w): w for w in (expert.embed_tokens.weight, expert.lm_head.weight)
            }.values():
                p.requires_grad_(True)
                expert._row_hooks.append(p.register_hook(_row_mask_hook(rows.to(p.device))))
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
