"""Gemma 1-3: scaled embeddings (inside HF's embedding module), ``(1 + w)`` RMSNorms (inside the
modules), and from Gemma2 on sandwich norms, ``query_pre_attn_scalar``, soft-capping and
alternating sliding-window layers."""

from __future__ import annotations

import torch

from .base import Architecture, LayerAttention


class Gemma(Architecture):
    """Gemma 1: a Llama layer; the embedding module multiplies by sqrt(hidden_size) itself."""

    family = "gemma"


class Gemma2(Architecture):
    """Sandwich norms around attention and MLP, softmax scale ``query_pre_attn_scalar ** -0.5``,
    ``attn_logit_softcapping`` on the attention logits, ``final_logit_softcapping`` on the logits
    and ``sliding_window`` on the ``sliding_attention`` layers."""

    family = "gemma2"
    #: HF's Gemma2 refuses SDPA (it cannot soft-cap); the joint attention soft-caps itself
    attn_implementation = "eager"
    implemented = frozenset(
        {
            "query_pre_attn_scalar",
            "sliding_window",
            "attn_logit_softcapping",
            "final_logit_softcapping",
        }
    )
    windows = "layer_types"
    layer_parts = (
        *Architecture.layer_parts,
        "pre_feedforward_layernorm",
        "post_feedforward_layernorm",
    )

    def layer_attention(self, i: int) -> LayerAttention:
        return LayerAttention(
            scale=self.config.query_pre_attn_scalar**-0.5,
            softcap=self.config.attn_logit_softcapping,
            window=self.window(i),
        )

    def post_attention(self, layer, h, a):
        h = h + layer.post_attention_layernorm(layer.self_attn.o_proj(a))
        return h + layer.post_feedforward_layernorm(layer.mlp(layer.pre_feedforward_layernorm(h)))

    def logits(self, model, h):
        logits = model.get_output_embeddings()(h)
        cap = self.config.final_logit_softcapping
        if cap is not None:
            logits = torch.tanh(logits / cap) * cap
        return logits


class Gemma3Text(Gemma2):
    """Gemma2's layer + per-head q/k RMSNorms and one rotary table per layer type (local and
    global theta). HF's Gemma3 attention does not pass ``attn_logit_softcapping`` to its kernel,
    so a config that sets it is refused rather than silently ignored."""

    family = "gemma3_text"
    attn_implementation = "sdpa"
    implemented = frozenset(
        {
            "query_pre_attn_scalar",
            "sliding_window",
            "final_logit_softcapping",
            "_sliding_window_pattern",
        }
    )

    def layer_attention(self, i: int) -> LayerAttention:
        return LayerAttention(
            scale=self.config.query_pre_attn_scalar**-0.5,
            window=self.window(i),
            rope=self.layer_type(i),
        )

    def rope(self, model, h, positions):
        rotary = model.get_decoder().rotary_emb
        tables = {}
        for kind in sorted(set(self.config.layer_types)):
            cos, sin = rotary(h, positions[None], kind)
            tables[kind] = (cos[0], sin[0])
        return tables

    def qkv(self, layer, h):
        attn = layer.self_attn
        x = layer.input_layernorm(h)
        n, d = x.shape[0], self.head_dim
        q = attn.q_norm(attn.q_proj(x).view(n, -1, d))
        k = attn.k_norm(attn.k_proj(x).view(n, -1, d))
        return q, k, attn.v_proj(x).view(n, -1, d)
