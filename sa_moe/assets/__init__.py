"""The shipped assets (default tokenizers, the text corpus), located by one function.

``asset_dir(name)`` is the folder of one asset inside the installed package; a missing one is a
clear error naming the command that regenerates it (``python -m sa_moe.assets.regenerate``). The
regeneration code lives in ``sa_moe.assets.regenerate`` and is never imported when an asset is
loaded.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from sa_moe.errors import SaMoeError

VQVAE = "vqvae_tabletop64"  #: the default image tokenizer (VQ-VAE, 64 px -> 8x8, codebook 256)
FAST = "fast_tabletop"  #: the default FAST action tokenizer (T=10, D=7, scale 10)
TEXT_TOKENIZER = "tokenizer"  #: the default byte-level BPE text tokenizer
CORPUS = "corpus"  #: the text corpus the BPE is trained on
#: asset -> the ``--what`` of ``python -m sa_moe.assets.regenerate`` that writes it
REGENERATE = {VQVAE: "vqvae", FAST: "fast", TEXT_TOKENIZER: "text", "speech_units": "units"}


class AssetError(SaMoeError, FileNotFoundError):
    """A shipped asset that is missing or incomplete."""


def assets_root() -> Path:
    """The package's ``sa_moe/assets`` folder."""
    return Path(str(resources.files("sa_moe") / "assets"))


def asset_dir(name: str, *, must_have: str | None = None) -> Path:
    """The folder of asset ``name``; ``must_have``: a file that must exist in it."""
    d = assets_root() / name
    missing = d / must_have if must_have else d
    if not missing.exists():
        how = REGENERATE.get(name)
        fix = (
            f"regenerate it with `python -m sa_moe.assets.regenerate --what {how}`"
            if how
            else "reinstall sa-moe"
        )
        raise AssetError(f"shipped asset {name!r}: {missing} is missing; {fix}")
    return d
