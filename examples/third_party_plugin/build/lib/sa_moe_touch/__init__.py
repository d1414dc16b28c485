"""sa-moe-touch: a force/torque ("touch") modality for sa-moe, shipped as a separate package."""

__version__ = "0.1.0"
