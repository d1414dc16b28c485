import numpy as np
import pytest
import torch

from sa_moe.plugins.speech.tts import EspeakSynthesizer

INSTRUCTION = "Pick up the black bowl and place it on the plate."


@pytest.fixture(scope="session")
def synth(tmp_path_factory) -> EspeakSynthesizer:
    return EspeakSynthesizer(cache_dir=tmp_path_factory.mktemp("tts_cache"))


@pytest.fixture(scope="session")
def utterance(synth) -> np.ndarray:
    """A real synthesized instruction (about 3 s at 16 kHz)."""
    return synth.synthesize(INSTRUCTION, seed=7)


@pytest.fixture(autouse=True)
def _seed_and_threads():
    torch.manual_seed(0)
    yield
