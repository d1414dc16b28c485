"""Registers the speech plugins: the speech modality, the `espeak` voice, the two streaming encoders and the
speech front end that wraps one of them (fbank + encoder + adapter into the expert width)."""

from __future__ import annotations

from sa_moe.registry import hookimpl


@hookimpl
def sa_moe_register_encoders(register):  # noqa: D103
    register(
        "speech_frontend",
        "sa_moe.plugins.speech.frontend:SpeechFrontEnd",
        description="16 kHz speech in: log-mel -> streaming encoder -> frame-concat MLP adapter",
    )
    register(
        "mamba_streaming",
        "sa_moe.plugins.speech.mamba:build_mamba_encoder",
        description="conv subsampling 100->25 Hz + transformers Mamba stack, stateful across blocks",
    )
    register(
        "causal_transformer",
        "sa_moe.plugins.speech.transformer:build_causal_transformer_encoder",
        description="conv subsampling + causal Transformer with chunked attention and a KV cache",
    )


@hookimpl
def sa_moe_register_modalities(register):  # noqa: D103
    register(
        "speech",
        "sa_moe.plugins.speech.modality:SpeechModality",
        description="speech in: the user's 16 kHz audio -> front-end embeddings, <|speech_start|>..<|speech_end|>",
    )


@hookimpl
def sa_moe_register_voices(register):  # noqa: D103
    register(
        "espeak",
        "sa_moe.plugins.speech.tts:EspeakSynthesizer",
        description="espeak-ng text-to-speech for data (16 kHz, seeded speakers, disk cache)",
    )
