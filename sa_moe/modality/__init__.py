"""The modality interface every first- and third-party modality plugin implements."""

from sa_moe.modality.base import (
    AUDIO,
    BindContext,
    Content,
    Decoded,
    Modality,
    ModalityError,
    Pipeline,
    Step,
    StreamSource,
)
from sa_moe.sequence.modality import ModalitySpec

__all__ = [
    "AUDIO",
    "BindContext",
    "Content",
    "Decoded",
    "Modality",
    "ModalityError",
    "ModalitySpec",
    "Pipeline",
    "Step",
    "StreamSource",
]
