"""Registers the action modality's tokenizer and helpers with ``sa_moe.registry``."""

from __future__ import annotations

from sa_moe.registry import hookimpl


@hookimpl
def sa_moe_register_tokenizers(register) -> None:
    """FAST action tokenizer (``FastActionTokenizer.fit`` / ``.from_pretrained(dir)``) and
    ``default_fast``, the shipped one fitted on 10 Hz TabletopEnv chunks."""
    register(
        "fast",
        "sa_moe.plugins.action.fast:FastActionTokenizer",
        modality="action",
        description="FAST: DCT + BPE action tokenizer (scipy.fft + tokenizers)",
    )
    register(
        "default_fast",
        "sa_moe.plugins.action.fast:FastActionTokenizer.default",
        modality="action",
        description="shipped FAST tokenizer (T=10, D=7, scale 10) fitted on TabletopEnv actions",
    )


@hookimpl
def sa_moe_register_modalities(register) -> None:
    """``action``: FAST ids out -> raw actions (normalise, FAST, vocabulary, gripper)."""
    register(
        "action",
        "sa_moe.plugins.action.modality:ActionModality",
        description="action out: FAST ids -> robot actions, <|action_start|>..<|action_end|>",
    )
