import pytest
import torch
from transformers import LlamaConfig, MistralConfig, Qwen2Config

from sa_moe.model import Expert

GEOM = dict(num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2, head_dim=16)


def tiny_config(arch: str, **kw):
    base = dict(vocab_size=97, hidden_size=64, intermediate_size=96, max_position_embeddings=512)
    base.update(GEOM)
    if arch == "llama":
        base.update(
            rope_parameters={
                "rope_type": "llama3",
                "rope_theta": 500000.0,
                "factor": 8.0,
                "low_freq_factor": 1.0,
                "high_freq_factor": 4.0,
                "original_max_position_embeddings": 64,
            }
        )
        base.update(kw)
        return LlamaConfig(**base)
    if arch == "qwen2":
        base.update(rope_theta=1e6, vocab_size=113, hidden_size=96, intermediate_size=128)
        base.update(kw)
        return Qwen2Config(**base)
    if arch == "mistral":
        base.update(rope_theta=10000.0, sliding_window=None, vocab_size=89)
        base.update(kw)
        return MistralConfig(**base)
    raise ValueError(arch)


@pytest.fixture(scope="session")
def saved_experts(tmp_path_factory):
    """Tiny Llama / Qwen2 / Mistral checkpoints saved with save_pretrained (real loading path)."""
    root = tmp_path_factory.mktemp("experts")
    paths = {}
    for i, arch in enumerate(("llama", "qwen2", "mistral")):
        e = Expert.from_config(arch, tiny_config(arch), seed=i)
        p = root / arch
        e.save_pretrained(p)
        paths[arch] = p
    return paths


@pytest.fixture
def experts(saved_experts):
    return {k: Expert.from_pretrained(k, p) for k, p in saved_experts.items()}


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(1234)
