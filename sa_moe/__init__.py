"""sa-moe: compose pretrained experts into full-duplex multimodal models (SA-MoE, after ELLSA)."""

__version__ = "0.1.0"
