"""The interleaved time-block format: layout as data, timelines, builder, history windows."""

from sa_moe.sequence.builder import (
    IGNORE_INDEX,
    EmbedSource,
    SequenceBatch,
    SequenceBuilder,
    SequenceBuildError,
)
from sa_moe.sequence.history import HistoryPolicy
from sa_moe.sequence.layout import (
    DUMMY_ACTION,
    EXPERT_VARIANTS,
    MODES,
    SYSTEM_PROMPTS,
    LayoutError,
    Segment,
    TimeBlockLayout,
    layout_048s,
    layout_1s,
    layout_preset,
    prompt_segment,
)
from sa_moe.sequence.modality import PRESET_SPECS, ModalitySpec
from sa_moe.sequence.timeline import BlockEvents, EpisodeTimeline, text_blocks
from sa_moe.sequence.tokens import PAPER_NAMES, SpecialTokenError, SpecialTokenIds

__all__ = [
    "PRESET_SPECS",
    "DUMMY_ACTION",
    "EXPERT_VARIANTS",
    "IGNORE_INDEX",
    "MODES",
    "PAPER_NAMES",
    "SYSTEM_PROMPTS",
    "BlockEvents",
    "EmbedSource",
    "EpisodeTimeline",
    "HistoryPolicy",
    "LayoutError",
    "ModalitySpec",
    "Segment",
    "SequenceBatch",
    "SequenceBuildError",
    "SequenceBuilder",
    "SpecialTokenError",
    "SpecialTokenIds",
    "TimeBlockLayout",
    "layout_048s",
    "layout_1s",
    "layout_preset",
    "prompt_segment",
    "text_blocks",
]
