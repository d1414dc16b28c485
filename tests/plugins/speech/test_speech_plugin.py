import torch

from sa_moe.plugins.speech.frontend import SpeechFrontEnd
from sa_moe.plugins.speech.mamba import MambaStreamingEncoder, build_mamba_encoder
from sa_moe.plugins.speech.modality import SpeechModality
from sa_moe.plugins.speech.transformer import (
    CausalTransformerEncoder,
    build_causal_transformer_encoder,
)
from sa_moe.plugins.speech.tts import EspeakSynthesizer
from sa_moe.registry import available, lookup


def test_registered_under_the_configured_names():
    assert {"mamba_streaming", "causal_transformer"} <= set(available("encoder"))
    assert lookup("encoder", "mamba_streaming") is build_mamba_encoder
    assert lookup("encoder", "causal_transformer") is build_causal_transformer_encoder
    assert lookup("voice", "espeak") is EspeakSynthesizer
    assert lookup("modality", "speech") is SpeechModality
    assert lookup("encoder", "speech_frontend") is SpeechFrontEnd


def test_encoder_swap_by_name_gives_the_same_block_interface():
    for name, cls in (
        ("mamba_streaming", MambaStreamingEncoder),
        ("causal_transformer", CausalTransformerEncoder),
    ):
        enc = lookup("encoder", name)("tiny")
        assert isinstance(enc, cls)
        se = SpeechFrontEnd(enc, hidden_size=16).eval()
        se.reset()
        with torch.no_grad():
            assert se.block_embeddings(torch.rand(16000) * 0.2 - 0.1).shape == (5, 16)
