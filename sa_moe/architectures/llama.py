"""Llama-shaped families: pre-norm layers with separate q/k/v projections and a gated MLP.

Each class differs from ``Architecture`` (Llama itself) only in the pieces it overrides; every
override mirrors the family's ``modeling_<family>.py`` in transformers 5.x line by line.
"""

from __future__ import annotations

import torch.nn.functional as F

from .base import Architecture, LayerAttention


class Mistral(Architecture):
    """Llama + ``sliding_window`` on every layer."""

    family = "mistral"
    implemented = frozenset({"sliding_window"})
    windows = "all"


class Qwen2(Architecture):
    """Llama with q/k/v biases (in the modules) + windows on the layers ``layer_types`` names."""

    family = "qwen2"
    implemented = frozenset({"sliding_window", "use_sliding_window", "max_window_layers"})
    windows = "layer_types"


class Qwen3(Qwen2):
    """Qwen2 + RMSNorm over each head of q and k (before RoPE)."""

    family = "qwen3"

    def qkv(self, layer, h):
        attn = layer.self_attn
        x = layer.input_layernorm(h)
        n, d = x.shape[0], self.head_dim
        q = attn.q_norm(attn.q_proj(x).view(n, -1, d))
        k = attn.k_norm(attn.k_proj(x).view(n, -1, d))
        return q, k, attn.v_proj(x).view(n, -1, d)


class Emu3Text(Architecture):
    """Emu3's text decoder: Llama + dropout (``attention_dropout``) on both residual branches."""

    family = "emu3_text_model"

    def post_attention(self, layer, h, a):
        h = h + layer.dropout(layer.self_attn.o_proj(a))
        return h + layer.dropout(layer.mlp(layer.post_attention_layernorm(h)))

    def causal_lm_class(self) -> type:
        from transformers import Emu3ForCausalLM

        return Emu3ForCausalLM


class SmolLM3(Qwen2):
    """Llama + NoPE layers (``no_rope_layers[i] == 0``: no RoPE) + windows by ``layer_types``."""

    family = "smollm3"
    implemented = Qwen2.implemented | {"no_rope_layers", "no_rope_layer_interval"}

    def layer_attention(self, i: int) -> LayerAttention:
        rope = "default" if self.config.no_rope_layers[i] else None
        return LayerAttention(scale=self.head_dim**-0.5, window=self.window(i), rope=rope)


class Granite(Architecture):
    """Llama + four multipliers: embeddings, residual branches, softmax scale, logits."""

    family = "granite"
    implemented = frozenset(
        {"embedding_multiplier", "residual_multiplier", "attention_multiplier", "logits_scaling"}
    )

    def layer_attention(self, i: int) -> LayerAttention:
        return LayerAttention(scale=float(self.config.attention_multiplier))

    def embed_inputs(self, model, h):
        return h * self.config.embedding_multiplier

    def post_attention(self, layer, h, a):
        m = self.config.residual_multiplier
        h = h + layer.self_attn.o_proj(a) * m
        return h + layer.mlp(layer.post_attention_layernorm(h)) * m

    def logits(self, model, h):
        return model.get_output_embeddings()(h) / self.config.logits_scaling


class Starcoder2(Architecture):
    """LayerNorm (with bias) layers, a plain MLP (``c_fc``/``c_proj``), biases, dropouts on the
    embeddings and the attention output, and ``sliding_window`` on every layer."""

    family = "starcoder2"
    implemented = frozenset({"sliding_window"})
    windows = "all"
    lora_modules = {**Architecture.lora_modules, "mlp": ("c_fc", "c_proj")}

    def embed_inputs(self, model, h):
        decoder = model.get_decoder()
        return F.dropout(h, p=self.config.embedding_dropout, training=decoder.training)

    def post_attention(self, layer, h, a):
        attn = layer.self_attn
        out = F.dropout(attn.o_proj(a), p=attn.residual_dropout, training=attn.training)
        h = h + out
        return h + layer.mlp(layer.post_attention_layernorm(h))
