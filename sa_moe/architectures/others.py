"""Families whose layer is not Llama-shaped: Phi-3 (fused projections, partial rotary), OLMo2
(post-norm residuals, q/k norms over the whole projection) and Cohere (parallel residual,
LayerNorm, interleaved RoPE, logit scale)."""

from __future__ import annotations

from transformers.models.cohere.modeling_cohere import apply_rotary_pos_emb as _cohere_rope
from transformers.models.phi3.modeling_phi3 import apply_rotary_pos_emb as _phi3_rope

from .base import Architecture


class Phi3(Architecture):
    """One fused ``qkv_proj`` and ``gate_up_proj`` (inside the MLP), RoPE on the first
    ``partial_rotary_factor * head_dim`` dims, residual dropouts, windows on every layer."""

    family = "phi3"
    implemented = frozenset({"sliding_window"})
    windows = "all"
    partial_rotary = True
    apply_rotary = staticmethod(_phi3_rope)
    layer_parts = (
        "self_attn.qkv_proj",
        "self_attn.o_proj",
        "mlp",
        "input_layernorm",
        "post_attention_layernorm",
    )
    # LoRA on one of q, k, v adapts the fused projection (all three)
    lora_modules = {
        "q": ("qkv_proj",),
        "k": ("qkv_proj",),
        "v": ("qkv_proj",),
        "o": ("o_proj",),
        "mlp": ("gate_up_proj", "down_proj"),
    }

    def qkv(self, layer, h):
        x = layer.input_layernorm(h)
        n, d = x.shape[0], self.head_dim
        c = self.config
        q, k, v = layer.self_attn.qkv_proj(x).split(
            [c.num_attention_heads * d, c.num_key_value_heads * d, c.num_key_value_heads * d], -1
        )
        return q.view(n, -1, d), k.view(n, -1, d), v.view(n, -1, d)

    def post_attention(self, layer, h, a):
        h = h + layer.resid_attn_dropout(layer.self_attn.o_proj(a))
        return h + layer.resid_mlp_dropout(layer.mlp(layer.post_attention_layernorm(h)))


class Olmo2(Architecture):
    """No input norm: RMSNorm over the whole q and k projections, then post-norms on the
    attention and MLP outputs before each residual add."""

    family = "olmo2"
    layer_parts = (
        "self_attn.q_proj",
        "self_attn.k_proj",
        "self_attn.v_proj",
        "self_attn.o_proj",
        "self_attn.q_norm",
        "self_attn.k_norm",
        "mlp",
        "post_attention_layernorm",
        "post_feedforward_layernorm",
    )

    def qkv(self, layer, h):
        attn = layer.self_attn
        n, d = h.shape[0], self.head_dim
        q = attn.q_norm(attn.q_proj(h)).view(n, -1, d)
        k = attn.k_norm(attn.k_proj(h)).view(n, -1, d)
        return q, k, attn.v_proj(h).view(n, -1, d)

    def post_attention(self, layer, h, a):
        h = h + layer.post_attention_layernorm(layer.self_attn.o_proj(a))
        return h + layer.post_feedforward_layernorm(layer.mlp(h))


class Cohere(Architecture):
    """Parallel residual (``h + attn(x) + mlp(x)`` with one input LayerNorm), optional per-head
    LayerNorms on q and k (``use_qk_norm``), interleaved RoPE and ``logit_scale``."""

    family = "cohere"
    implemented = frozenset({"logit_scale", "use_qk_norm"})
    apply_rotary = staticmethod(_cohere_rope)
    layer_parts = (
        "self_attn.q_proj",
        "self_attn.k_proj",
        "self_attn.v_proj",
        "self_attn.o_proj",
        "mlp",
        "input_layernorm",
    )

    def qkv(self, layer, h):
        attn = layer.self_attn
        x = layer.input_layernorm(h)
        n, d = x.shape[0], self.head_dim
        q, k = attn.q_proj(x).view(n, -1, d), attn.k_proj(x).view(n, -1, d)
        if attn.use_qk_norm:
            q, k = attn.q_norm(q), attn.k_norm(k)
        return q, k, attn.v_proj(x).view(n, -1, d)

    def post_attention(self, layer, h, a):
        # the MLP reads the same normed input as the attention: recompute it (cheap, no state)
        x = layer.input_layernorm(h)
        return h + layer.self_attn.o_proj(a) + layer.mlp(x)

    def logits(self, model, h):
        return model.get_output_embeddings()(h) * self.config.logit_scale
