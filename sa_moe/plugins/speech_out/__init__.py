"""Speech outputs: the model's own voice, streaming block by block (``base.SpeechOutput``).

``embedded_units`` (``embedded.UnitSynthesizer``) is the default that trains here in stage 3,
``espeak_cascade`` (``cascade.EspeakCascade``) the text-to-speech baseline, ``cosyvoice2``
(``cosyvoice.CosyVoice2Output``) the paper-size slot. The names below are imported on first use,
so registering the plugins (``plugin.py``) imports no torch.
"""

from __future__ import annotations

from typing import Any

__all__ = ["SpeechOutput", "SpeechOutputError", "StepReport", "place_chunks"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from . import base

        return getattr(base, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
