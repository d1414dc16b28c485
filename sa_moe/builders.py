"""Typed builders: one call gives a built ``System`` for a shipped experiment.

``ellsa(size="tiny")`` is ``build(compose(["experiment=ellsa", "size=tiny"]))``; tests,
benchmarks and notebooks call these instead of wiring experts, layout and modalities by hand::

    from sa_moe.builders import ellsa
    system = ellsa(env="tabletop", overrides=["env.image_size=64"])
    session = DuplexSession(system)
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

from sa_moe.build import System, build
from sa_moe.conf import compose


def experiment(
    name: str,
    *,
    size: str = "tiny",
    env: str | None = None,
    overrides: Sequence[str] = (),
    parts: Collection[str] | None = None,
) -> System:
    """The shipped (or a plugin's) experiment ``name`` built at ``size``; ``env`` picks the
    simulator (None: the experiment's default env is not built)."""
    args = [f"experiment={name}", f"size={size}"]
    if env is not None:
        args.append(f"env={env}")
    cfg = compose([*args, *overrides])
    if parts is None:
        parts = ("model", "tokenizers", "encoders", "modalities", "layout", "voice")
        if env is not None:
            parts = (*parts, "env")
    return build(cfg, parts=parts)


def ellsa(**kw) -> System:
    """ELLSA: speech+text | vision+action, 1 s blocks."""
    return experiment("ellsa", **kw)


def ellsa_sva(**kw) -> System:
    """3 experts: speech+text | vision | action."""
    return experiment("ellsa_sva", **kw)


def ellsa_sta(**kw) -> System:
    """3 experts: speech | text | vision+action."""
    return experiment("ellsa_sta", **kw)


def ellsa_block048(**kw) -> System:
    """ELLSA with 0.48 s blocks."""
    return experiment("ellsa_block048", **kw)


def dense(**kw) -> System:
    """One expert for every modality (the dense baseline)."""
    return experiment("dense", **kw)


def ellsa_calvin(**kw) -> System:
    """ELLSA for the CALVIN-like play table."""
    return experiment("ellsa_calvin", **kw)


def ellsa_encoder_swap(**kw) -> System:
    """ELLSA with the causal Transformer speech encoder."""
    return experiment("ellsa_encoder_swap", **kw)
