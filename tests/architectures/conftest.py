from __future__ import annotations

from pathlib import Path

import pytest
import torch
from transformers import AutoModelForCausalLM

from sa_moe.model import Expert

from .families import FAMILIES, perturb, tiny_config

torch.set_num_threads(1)


class Checkpoints:
    """Tiny perturbed checkpoints saved with ``save_pretrained``, made once per session and name,
    loaded back the way users load theirs (``Expert.from_pretrained``)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.paths: dict[str, Path] = {}

    def path(self, family: str, **overrides) -> Path:
        key = family + "".join(f"-{k}={v}" for k, v in sorted(overrides.items()))
        if key not in self.paths:
            seed = sorted(FAMILIES).index(family)
            e = Expert.from_config(family, tiny_config(family, **overrides), seed=seed)
            assert perturb(e.hf_model, seed) > 0
            p = self.root / key
            e.save_pretrained(p)
            self.paths[key] = p
        return self.paths[key]

    def expert(self, family: str, name: str | None = None, **overrides) -> Expert:
        return Expert.from_pretrained(name or family, self.path(family, **overrides))

    def hf_eager(self, family: str, **overrides):
        """The same checkpoint as a plain HF model with eager attention (for the reference)."""
        e = self.expert(family, **overrides)  # the adapter's loader (Emu3 has no Auto class)
        cls = e.architecture.causal_lm_class() or AutoModelForCausalLM
        return cls.from_pretrained(
            self.path(family, **overrides), attn_implementation="eager", local_files_only=True
        ).eval()


@pytest.fixture(scope="session")
def checkpoints(tmp_path_factory) -> Checkpoints:
    return Checkpoints(tmp_path_factory.mktemp("families"))


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(1234)
