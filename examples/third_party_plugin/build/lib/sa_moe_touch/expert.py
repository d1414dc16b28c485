"""The touch expert builder: a Llama-family decoder that fits into an SA-MoE model."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from transformers import LlamaConfig

from sa_moe.model import Expert


def build_touch_expert(
    name: str,
    context: Any,
    *,
    match: str = "speech",
    hidden_size: int = 48,
    intermediate_size: int = 128,
    vocab_size: int = 256,
    rope_theta: float = 10_000.0,
    seed: int = 7,
    path_key: str = "touch_llm",
) -> Expert:
    """Load ``paths.<path_key>`` if set; else a new random expert whose attention geometry
    (layers, heads, KV heads, head_dim) copies the already-built expert ``match``.

    There is no pretrained touch LLM to start from, so the new expert is trained from scratch in
    stage 2; its width (``hidden_size``) is free, since SA-MoE only joins attention geometry.
    """
    path = context.paths.get(path_key)
    if path:
        if not (Path(path) / "config.json").is_file():
            raise FileNotFoundError(
                f"touch expert {name!r}: paths.{path_key}={path!r} is not a save_pretrained "
                "directory; unset it to build a new expert"
            )
        return Expert.from_pretrained(name, path, dtype=context.dtype)
    if match not in context.experts:
        raise ValueError(
            f"touch expert {name!r} copies the geometry of expert {match!r}, which is not built "
            f"before it (built: {list(context.experts)}); list {match!r} earlier in model.experts"
        )
    g = context.experts[match].geometry
    config = LlamaConfig(
        vocab_size=vocab_size,
        hidden_size=hidden_size,
        intermediate_size=intermediate_size,
        num_hidden_layers=g.num_hidden_layers,
        num_attention_heads=g.num_attention_heads,
        num_key_value_heads=g.num_key_value_heads,
        head_dim=g.head_dim,
        rope_parameters={"rope_type": "default", "rope_theta": rope_theta},
        tie_word_embeddings=False,
    )
    return Expert.from_config(name, config, seed=seed).to(context.dtype)
