"""Built-in modalities, registered through the same hook a third-party plugin uses."""

from __future__ import annotations

from sa_moe.registry import Register, hookimpl

_WHERE = "sa_moe.sequence.modality"


@hookimpl
def sa_moe_register_modalities(register: Register) -> None:
    """Register the built-in ``ModalitySpec``s (the modality kind holds specs; stream processors
    such as the speech front end are encoders)."""
    register(
        "speech",
        f"{_WHERE}:SPEECH",
        description="speech input: encoder embeddings between <|speech_start|> and <|speech_end|>",
    )
    register(
        "image",
        f"{_WHERE}:IMAGE",
        description="image input: VQ token ids between <|image_start|> and <|image_end|>",
    )
    register(
        "text",
        f"{_WHERE}:TEXT",
        description="text output: up to a budget of ids or <|silence|>, <|text_start|>..<|text_end|>",
    )
    register(
        "action",
        f"{_WHERE}:ACTION",
        description="action output: FAST ids between <|action_start|> and <|action_end|>",
    )
