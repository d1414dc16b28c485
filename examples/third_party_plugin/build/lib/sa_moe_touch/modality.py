"""The touch modality: what a touch segment holds and how it is delimited."""

from __future__ import annotations

from sa_moe.sequence.modality import ModalitySpec

TOUCH_START = "<|touch_start|>"
TOUCH_END = "<|touch_end|>"

#: force/torque readings enter as encoder embeddings, one run per time block, processed by the
#: expert of role "touch".
TOUCH = ModalitySpec("touch", "embeddings", TOUCH_START, TOUCH_END, unit="embeddings", role="touch")
