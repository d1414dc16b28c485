"""Built-in modality specs: what a segment of each modality holds and how it is delimited.

A modality spec is the default a ``Segment`` inherits: its content kind (token ids or precomputed
embeddings), its boundary tokens, extra marker tokens (``<|silence|>`` for text), the unit its
budget counts, and the expert role that usually processes it. A modality plugin
(``sa_moe.modality.Modality``, registered through ``sa_moe_register_modalities``) carries its spec
as the class attribute ``spec``; ``sa_moe.build`` resolves every segment's modality through the
registry.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from sa_moe.errors import SaMoeError
from sa_moe.sequence import tokens as tk


class ModalitySpecError(SaMoeError, ValueError):
    """An inconsistent ModalitySpec."""


Content = Literal["ids", "embeddings"]


@dataclass(frozen=True)
class ModalitySpec:
    """Defaults for segments of one modality.

    name: the modality name segments refer to (``"speech"``).
    content: ``"embeddings"`` (vectors [n, hidden] from an encoder) or ``"ids"`` (token ids).
    start_token, end_token: boundary tokens around every segment of this modality.
    markers: extra special tokens that appear inside the segment (``<|silence|>`` for text).
    unit: what a segment budget counts (``"embeddings"``, ``"tokens"``, ``"frames"``).
    role: the expert role that processes it by default (``"speech"``, ``"vision"``, ...).
    """

    name: str
    content: Content
    start_token: str
    end_token: str
    markers: tuple[str, ...] = ()
    unit: str = "tokens"
    role: str = ""

    def __post_init__(self) -> None:
        if self.content not in ("ids", "embeddings"):
            raise ModalitySpecError(
                f"ModalitySpec {self.name!r}: content must be 'ids' or 'embeddings', "
                f"got {self.content!r}"
            )
        if self.start_token == self.end_token:
            raise ModalitySpecError(
                f"ModalitySpec {self.name!r}: start and end token are both {self.start_token!r}; "
                "a decoder could not tell a segment's start from its end"
            )


SPEECH = ModalitySpec(
    "speech", "embeddings", tk.SPEECH_START, tk.SPEECH_END, unit="embeddings", role="speech"
)
IMAGE = ModalitySpec("image", "ids", tk.IMAGE_START, tk.IMAGE_END, unit="tokens", role="vision")
TEXT = ModalitySpec(
    "text", "ids", tk.TEXT_START, tk.TEXT_END, markers=(tk.SILENCE,), unit="tokens", role="text"
)
ACTION = ModalitySpec("action", "ids", tk.ACTION_START, tk.ACTION_END, unit="frames", role="action")
#: the system prompt: text ids between ``<|prompt_start|>`` and ``<|prompt_end|>``.
PROMPT = ModalitySpec("prompt", "ids", tk.PROMPT_START, tk.PROMPT_END, unit="tokens", role="text")

#: ELLSA's four first-party specs, the defaults of the layout presets. The registered modality
#: plugins (``sa_moe.plugins.*.modality``) carry these same objects as their ``spec``.
PRESET_SPECS: dict[str, ModalitySpec] = {m.name: m for m in (SPEECH, IMAGE, TEXT, ACTION)}
