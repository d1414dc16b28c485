"""A third party's adapter, as docs/plugins.md ("Architecture adapters") writes it: OLMo (v1) is
a Llama layer with parameter-free LayerNorms (inside its modules) and an optional clamp of q, k
and v (``clip_qkv``), which the adapter must apply or refuse."""

from __future__ import annotations

from sa_moe.architectures import Architecture
from sa_moe.registry import hookimpl


class Olmo(Architecture):
    family = "olmo"
    implemented = frozenset({"clip_qkv"})

    def qkv(self, layer, h):
        q, k, v = super().qkv(layer, h)
        c = self.config.clip_qkv
        if c is not None:  # HF clamps the projections before the head split: same elements
            q, k, v = (t.clamp(min=-c, max=c) for t in (q, k, v))
        return q, k, v


@hookimpl
def sa_moe_register_architectures(register):
    """Register the OLMo adapter under its HF model_type."""
    register("olmo", "tests.architectures.olmo_adapter:Olmo", description="OLMo v1")
