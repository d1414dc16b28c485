"""Tiny but real systems for duplex sessions: tiny Llama experts, the embedded text tokenizer, the
tiny streaming Mamba speech front end, a (random-init) VQ-VAE and FAST fitted on smooth chunks."""

import numpy as np
import pytest
import torch
from transformers import LlamaConfig

from sa_moe.build import System
from sa_moe.model import Expert
from sa_moe.plugins.action import FastActionTokenizer, QuantileNormalizer
from sa_moe.plugins.action.modality import ActionModality
from sa_moe.plugins.speech.frontend import build_speech_frontend
from sa_moe.plugins.speech.mamba import build_mamba_encoder
from sa_moe.plugins.speech.modality import SpeechModality
from sa_moe.plugins.text.modality import TextModality
from sa_moe.plugins.text.tokenizer import TextTokenizer
from sa_moe.plugins.vision.modality import ImageModality
from sa_moe.plugins.vision.vqvae import VQImageTokenizer, VQVAEConfig
from sa_moe.sequence import layout_1s

GEOM = dict(num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2, head_dim=16)


def smooth_chunks(n=300, T=10, D=7, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)[None, :, None]
    a = rng.uniform(-0.8, 0.8, (n, 1, D)) * np.cos(np.pi * t * rng.uniform(0.2, 1.0, (n, 1, D)))
    a[..., -1] = np.where(rng.random((n, 1)) > 0.5, 1.0, -1.0)
    return a


@pytest.fixture(scope="session")
def fast_tok():
    chunks = smooth_chunks()
    norm = QuantileNormalizer.fit(chunks.reshape(-1, 7))
    return FastActionTokenizer.fit(
        norm.normalize(chunks), scale=10, vocab_size=256, normalizer=norm
    )


def make_system(fast_tok, *, mode="default", history=True, seed=0, image=True, constrain=True):
    """A hand-assembled System (no config): tiny Llama experts, the embedded text tokenizer, the
    tiny streaming Mamba front end, a random VQ-VAE at image ids [0, 256), FAST at the top of the
    action expert's 1400 ids."""
    torch.manual_seed(seed)
    text = TextTokenizer.default()
    speech_llm = Expert.from_config(
        "speech",
        LlamaConfig(
            vocab_size=text.vocab_size,
            hidden_size=64,
            intermediate_size=128,
            rope_theta=5e5,
            **GEOM,
        ),
        seed=seed,
    )
    action_llm = Expert.from_config(
        "action",
        LlamaConfig(vocab_size=1400, hidden_size=96, intermediate_size=160, rope_theta=1e6, **GEOM),
        seed=seed + 1,
    )
    layout = layout_1s(mode=mode)
    if not history:
        from dataclasses import replace

        layout = replace(layout, segments=tuple(replace(s, history=None) for s in layout.segments))
    frontend = build_speech_frontend(build_mamba_encoder("tiny"), hidden_size=64).eval()
    modalities = [
        SpeechModality(frontend),
        TextModality(text),
        ActionModality(fast_tok, last_id=1399, constrain=constrain),
    ]
    if image:
        vq = VQImageTokenizer.from_config(VQVAEConfig(codebook_size=256))
        cams = {"image_front": "front", "image_wrist": "wrist", "image": None}
        modalities.append(ImageModality(vq, cameras=cams, offset=0))
    system = System.assemble([speech_llm, action_llm], layout, modalities)
    system.model.eval()
    return system


@pytest.fixture
def system(fast_tok):
    return make_system(fast_tok)
