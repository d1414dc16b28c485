"""Built-in modalities, registered through the same hook a third-party plugin uses."""

from __future__ import annotations

from sa_moe.registry import hookimpl


@hookimpl
def sa_moe_register_modalities(register):  # noqa: ANN001 - pluggy passes the host's callback
    """Register the speech, image, text and action modality specs (``ModalitySpec``)."""
    where = "sa_moe.sequence.modality"
    register(
        "speech",
        f"{where}:SPEECH",
        description="speech input: encoder embeddings, <|speech_start|>..<|speech_end|>",
    )
    register(
        "image",
        f"{where}:IMAGE",
        description="image input: VQ token ids, <|image_start|>..<|image_end|>",
    )
    register(
        "text",
        f"{where}:TEXT",
        description="text output: ids or <|silence|>, <|text_start|>..<|text_end|>",
    )
    register(
        "action",
        f"{where}:ACTION",
        description="action output: FAST ids, <|action_start|>..<|action_end|>",
    )
