"""The duplex runtime: block-by-block streaming sessions that listen, look, speak and act."""

from .latency import STAGES, LatencyReport, StageClock
from .parts import DuplexParts, RuntimeSetupError, parts_from_system
from .session import BlockInput, BlockOutput, DuplexSession, ItemOutput

__all__ = [
    "STAGES",
    "BlockInput",
    "BlockOutput",
    "DuplexParts",
    "DuplexSession",
    "ItemOutput",
    "LatencyReport",
    "RuntimeSetupError",
    "StageClock",
    "parts_from_system",
]
