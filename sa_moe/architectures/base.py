"""The architecture adapter: how one Hugging Face decoder family splits around SA-MoE's joint
attention, and the refusals that keep every accepted family exact.

An adapter is built from the checkpoint's config (``adapter = Family(config)``). Building it
refuses, by name, what the adapter does not reproduce: a rope type it has not verified, a
multiplier or soft-cap it does not apply, a layer type it does not know. It then answers, for the
modules of one HF causal LM, the pieces SA-MoE runs on an expert's own tokens:

- ``embed`` / ``embed_inputs``: token embeddings (with the family's scaling), then what HF applies
  to every input vector (precomputed ones too: Granite's multiplier, Starcoder2's dropout);
- ``rope``: cos/sin tables from the family's own rotary module, one per rope kind (layer type);
- ``qkv``: norms, Q/K/V projections (fused or not), per-head or per-projection q/k norms;
- ``rotate``: the family's own ``apply_rotary_pos_emb`` (interleaved, partial rotary, ...);
- ``layers[i]``: the attention parameters of layer ``i`` (softmax scale, soft-cap, window, rope);
- ``post_attention``: O projection, residual form (pre-norm, post-norm, parallel, sandwich) and
  multipliers around the MLP;
- ``final_norm`` / ``logits``: the last norm and the LM head with logit scaling or soft-capping.

Adapters hold no modules, only numbers derived from the config: every method receives the HF
modules it uses, so LoRA injection, FSDP wrapping and ``deepcopy`` never leave an adapter pointing
at stale modules, and the HF parameter names (checkpoints, LoRA targets) stay what they are.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import nn
from transformers.models.llama.modeling_llama import apply_rotary_pos_emb as _llama_rope

from sa_moe.errors import SaMoeError

#: where a plugin author reads how to add an adapter (named in every refusal)
ADAPTER_DOCS = "docs/plugins.md#architecture-adapters"

#: rope types whose tables do not depend on the positions of one call ("dynamic" and "longrope"
#: switch frequencies on the largest position seen, which differs per expert in SA-MoE)
VERIFIED_ROPE_TYPES = frozenset({"default", "linear", "llama3", "yarn"})
_ROPE_KEYS = frozenset(
    {
        "rope_type",
        "rope_theta",
        "factor",
        "original_max_position_embeddings",
        "low_freq_factor",
        "high_freq_factor",
        "attention_factor",
        "beta_fast",
        "beta_slow",
        "mscale",
        "mscale_all_dim",
        "truncate",
        "partial_rotary_factor",
    }
)
#: config keys that change what a decoder computes; a key matching this that the adapter does not
#: list in ``implemented`` (and whose value is not neutral) is refused by name
_FLAG = re.compile(
    r"multiplier|softcap|logit_scale|logits_scaling|scale_emb|scale_depth|_scalar$|sliding|"
    r"window|no_rope|qk_norm|qk_layernorm|parallel|rotary_pct|partial_rotary|bidirectional|"
    r"attention_chunk|embedding_scale|residual_scale|clip_qkv"
)
_LAYER_TYPES = frozenset({"full_attention", "sliding_attention"})


class UnsupportedExpertError(SaMoeError, TypeError):
    """The HF model cannot be an SA-MoE expert (names the family, piece or flag and the way out)."""


class UnsupportedArchitectureError(UnsupportedExpertError):
    """No architecture adapter is registered for the checkpoint's ``model_type``."""


class UnsupportedConfigError(UnsupportedExpertError):
    """The family's adapter does not implement a flag of this config (named in the message)."""


@dataclass(frozen=True)
class LayerAttention:
    """What the joint attention needs to know about one layer of one expert.

    scale: softmax scale of q.k (HF's ``scaling``); softcap: ``c * tanh(s / c)`` on the scaled
    logits, or None; window: a key at position p is visible to this expert's query at position q
    when ``q - p < window`` (None = full causal); rope: key of ``Architecture.rope``'s tables, or
    None for a layer without RoPE (SmolLM3's NoPE layers).
    """

    scale: float
    softcap: float | None = None
    window: int | None = None
    rope: str | None = "default"


def _neutral(value: Any) -> bool:
    return value is None or value is False or (isinstance(value, int | float) and value == 1)


class Architecture:
    """The Llama decoder, and the base every family adapter overrides piece by piece.

    Subclasses set ``family`` (the HF ``model_type``), ``implemented`` (the config flags they
    apply) and override the pieces that differ. See the module docstring for the contract.
    """

    family: ClassVar[str] = "llama"
    #: the attention implementation the HF model is loaded with (for using ``hf_model`` directly;
    #: SA-MoE's joint attention never calls it)
    attn_implementation: ClassVar[str] = "sdpa"
    #: modules every decoder layer must have (checked when the expert is built)
    layer_parts: ClassVar[tuple[str, ...]] = (
        "self_attn.q_proj",
        "self_attn.k_proj",
        "self_attn.v_proj",
        "self_attn.o_proj",
        "mlp",
        "input_layernorm",
        "post_attention_layernorm",
    )
    #: logical LoRA targets -> this family's module names
    lora_modules: ClassVar[dict[str, tuple[str, ...]]] = {
        "q": ("q_proj",),
        "k": ("k_proj",),
        "v": ("v_proj",),
        "o": ("o_proj",),
        "mlp": ("gate_proj", "up_proj", "down_proj"),
    }
    #: config flags (matched by ``_FLAG``) this adapter implements
    implemented: ClassVar[frozenset[str]] = frozenset()
    #: how sliding windows are configured: None (the family has none), "all" (every layer gets
    #: ``config.sliding_window``, Mistral-style) or "layer_types" (Qwen2, Gemma2/3, SmolLM3)
    windows: ClassVar[str | None] = None
    #: whether the family's rotary module and ``rotate`` handle ``partial_rotary_factor`` < 1
    partial_rotary: ClassVar[bool] = False
    #: the family's ``apply_rotary_pos_emb(q, k, cos, sin, unsqueeze_dim)``
    apply_rotary: ClassVar[Callable[..., tuple[torch.Tensor, torch.Tensor]]] = staticmethod(
        _llama_rope
    )

    def __init__(self, config: Any) -> None:
        self.config = config
        self.check(config)
        c = config
        self.head_dim: int = getattr(c, "head_dim", None) or c.hidden_size // c.num_attention_heads
        self.layers: tuple[LayerAttention, ...] = tuple(
            self.layer_attention(i) for i in range(c.num_hidden_layers)
        )

    # ---- refusals -----------------------------------------------------------------------------
    def refuse(self, what: str, way_out: str = "") -> UnsupportedConfigError:
        """An ``UnsupportedConfigError`` naming the family, the flag and the adapter docs."""
        return UnsupportedConfigError(
            f"{self.family} checkpoint: {what} is not implemented by the {self.family!r} "
            f"architecture adapter ({type(self).__module__}.{type(self).__name__}), so SA-MoE "
            f"would not reproduce the HF model exactly; {way_out + '; ' if way_out else ''}"
            f"to support it, extend or replace the adapter ({ADAPTER_DOCS})"
        )

    def check(self, config: Any) -> None:
        """Raise ``UnsupportedConfigError`` for the first flag of ``config`` this adapter does
        not implement (rope types, rope keys, layer types, multipliers, soft-caps, windows)."""
        for where, params in self._rope_parameter_sets(config):
            rope_type = params.get("rope_type", "default")
            if rope_type not in VERIFIED_ROPE_TYPES:
                raise self.refuse(
                    f"rope type {rope_type!r}{where}",
                    f"verified rope types: {', '.join(sorted(VERIFIED_ROPE_TYPES))}",
                )
            unknown = sorted(set(params) - _ROPE_KEYS)
            if unknown:
                raise self.refuse(f"rope parameter(s) {unknown}{where}")
            factor = params.get("partial_rotary_factor", 1.0)
            if factor != 1.0 and not self.partial_rotary:
                raise self.refuse(f"partial_rotary_factor={factor}{where}")
        if getattr(config, "use_bidirectional_attention", None):
            raise self.refuse("use_bidirectional_attention=True", "SA-MoE experts are causal")
        types = set(getattr(config, "layer_types", None) or ())
        allowed = _LAYER_TYPES if self.windows == "layer_types" else {"full_attention"}
        if types - allowed:
            raise self.refuse(f"layer type(s) {sorted(types - allowed)} (config.layer_types)")
        for key, value in config.to_dict().items():
            if key in self.implemented or not _FLAG.search(key) or _neutral(value):
                continue
            raise self.refuse(f"config flag {key}={value!r}")

    @staticmethod
    def _rope_parameter_sets(config: Any) -> list[tuple[str, dict]]:
        params = getattr(config, "rope_parameters", None) or {}
        if params and all(isinstance(v, dict) for v in params.values()):  # per layer type
            return [(f" (rope_parameters[{k!r}])", v) for k, v in params.items()]
        return [("", params)]

    # ---- per-layer attention parameters -------------------------------------------------------
    def layer_type(self, i: int) -> str:
        types = getattr(self.config, "layer_types", None)
        return types[i] if types else "full_attention"

    def window(self, i: int) -> int | None:
        """The sliding window of layer ``i`` (None = full causal attention)."""
        w = getattr(self.config, "sliding_window", None)
        if self.windows == "all":
            return w
        if self.windows == "layer_types" and self.layer_type(i) == "sliding_attention":
            return w
        return None

    def layer_attention(self, i: int) -> LayerAttention:
        """Layer ``i``'s softmax scale, soft-cap, window and rope kind (Llama: 1/sqrt(d))."""
        return LayerAttention(scale=self.head_dim**-0.5, window=self.window(i))

    # ---- the pieces ---------------------------------------------------------------------------
    def embed(self, model: nn.Module, ids: torch.Tensor) -> torch.Tensor:
        """ids [N] -> [N, hidden]: the input embedding module (Gemma's scaling lives inside)."""
        return model.get_input_embeddings()(ids)

    def embed_inputs(self, model: nn.Module, h: torch.Tensor) -> torch.Tensor:
        """[N, hidden] -> [N, hidden]: what HF applies to every input vector (``inputs_embeds``)."""
        return h

    def rope(
        self, model: nn.Module, h: torch.Tensor, positions: torch.Tensor
    ) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """{rope kind: (cos, sin) [N, rot_dim]} at ``positions`` [N] from the family's rotary."""
        cos, sin = model.get_decoder().rotary_emb(h, positions[None])
        return {"default": (cos[0], sin[0])}

    def rotate(
        self, q: torch.Tensor, k: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """q [N, H, d], k [N, Hkv, d], cos/sin [N, rot_dim] -> rotated q, k."""
        return type(self).apply_rotary(q, k, cos, sin, unsqueeze_dim=1)

    def qkv(
        self, layer: nn.Module, h: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Residual stream [N, hidden] -> q [N, H, d], k [N, Hkv, d], v [N, Hkv, d] before RoPE."""
        attn = layer.self_attn
        x = layer.input_layernorm(h)
        n, d = x.shape[0], self.head_dim
        return (
            attn.q_proj(x).view(n, -1, d),
            attn.k_proj(x).view(n, -1, d),
            attn.v_proj(x).view(n, -1, d),
        )

    def post_attention(self, layer: nn.Module, h: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Residual stream h [N, hidden] and attention output a [N, H * d] -> the layer's output."""
        h = h + layer.self_attn.o_proj(a)
        return h + layer.mlp(layer.post_attention_layernorm(h))

    def final_norm(self, model: nn.Module, h: torch.Tensor) -> torch.Tensor:
        """[N, hidden] -> [N, hidden] after the decoder's last norm."""
        return model.get_decoder().norm(h)

    def logits(self, model: nn.Module, h: torch.Tensor) -> torch.Tensor:
        """Final hidden states [N, hidden] -> logits [N, vocab] (with the family's scaling)."""
        return model.get_output_embeddings()(h)

    def causal_lm_class(self) -> type | None:
        """The HF class to build/load the model with, when ``AutoModelForCausalLM`` has none."""
        return None

    def lora_targets(self, targets: list[str]) -> list[str]:
        """Logical LoRA targets (q, k, v, o, mlp) -> module names; other names pass unchanged."""
        out: list[str] = []
        for t in targets:
            for m in self.lora_modules.get(t, (t,)):
                if m not in out:
                    out.append(m)
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}(family={self.family!r})"


Llama = Architecture
