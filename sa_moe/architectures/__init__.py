"""Architecture adapters: per-family knowledge of how an HF decoder layer splits around SA-MoE's
joint attention (``Architecture``), registered by ``model_type`` (kind ``architecture``).

``architecture_for(config)`` is the one registry lookup outside ``sa_moe.build``: ``Expert``
calls it when no adapter is handed to it, so ``sa_moe.model`` itself never touches the registry.
"""

from __future__ import annotations

from typing import Any

from .base import (
    ADAPTER_DOCS,
    VERIFIED_ROPE_TYPES,
    Architecture,
    LayerAttention,
    UnsupportedArchitectureError,
    UnsupportedConfigError,
    UnsupportedExpertError,
)

__all__ = [
    "ADAPTER_DOCS",
    "VERIFIED_ROPE_TYPES",
    "Architecture",
    "LayerAttention",
    "UnsupportedArchitectureError",
    "UnsupportedConfigError",
    "UnsupportedExpertError",
    "architecture_for",
]


def architecture_for(config: Any) -> Architecture:
    """The registered adapter of ``config.model_type``, built for ``config``.

    Raises ``UnsupportedArchitectureError`` naming the family when none is registered, and the
    adapter's ``UnsupportedConfigError`` for a flag of ``config`` it does not implement.
    """
    from sa_moe.registry import get_plugin_manager

    family = getattr(config, "model_type", None) or type(config).__name__
    registry = get_plugin_manager().registry("architecture")
    if family not in registry.names():
        raise UnsupportedArchitectureError(
            f"model family {family!r} ({type(config).__name__}) has no architecture adapter; "
            f"SA-MoE joins only families it reproduces exactly against Hugging Face "
            f"(registered: {', '.join(registry.names())}); add an adapter for {family!r} through "
            f"the sa_moe_register_architectures hook ({ADAPTER_DOCS})"
        )
    return registry.get(family)(config)
