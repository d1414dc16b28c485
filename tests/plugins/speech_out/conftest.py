"""Shared pieces of the speech-output tests: one thread, a seed, a tiny embedded synthesizer."""

import pytest
import torch

from tests.conftest import fast_tok, make_system  # noqa: F401

TINY_LM = {"d_model": 64, "layers": 2, "heads": 2, "ff": 128}


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)


def tiny_synthesizer(**kw):
    """An untrained ``UnitSynthesizer`` over the shipped units with a tiny LM (seeded)."""
    from sa_moe.plugins.speech_out.embedded import UnitSynthesizer

    args = dict(hidden_size=64, text_vocab=100, lm=TINY_LM, decoder_hidden=32)
    args.update(kw)
    return UnitSynthesizer(**args)
