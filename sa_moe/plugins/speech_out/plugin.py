"""Registers the speech outputs (the model's own voice): the embedded default ``embedded_units``,
the espeak-ng cascade baseline ``espeak_cascade`` and the paper-size slot ``cosyvoice2``."""

from __future__ import annotations

from sa_moe.registry import hookimpl


@hookimpl
def sa_moe_register_speech_outputs(register):  # noqa: D103
    register(
        "embedded_units",
        "sa_moe.plugins.speech_out.embedded:UnitSynthesizer",
        description="connector -> causal unit LM (25 Hz k-means units) -> unit-to-mel -> "
        "streaming Griffin-Lim, 16 kHz; trained in stage 3",
    )
    register(
        "espeak_cascade",
        "sa_moe.plugins.speech_out.cascade:EspeakCascade",
        description="baseline: each block's words spoken by espeak-ng (not end to end), 16 kHz",
    )
    register(
        "cosyvoice2",
        "sa_moe.plugins.speech_out.cosyvoice:CosyVoice2Output",
        description="paper-size slot: connector -> Qwen2 speech-token LM, flow and vocoder from "
        "local directories (nothing downloaded)",
    )
