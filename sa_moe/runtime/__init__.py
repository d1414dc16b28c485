"""The duplex runtime: block-by-block streaming sessions that listen, look, speak and act."""

from .backends import Backend, IncrementalBackend, ReprefillBackend
from .behaviour import Arm, BargeIn
from .errors import RuntimeSetupError
from .latency import STAGES, LatencyReport, StageClock
from .session import BlockInput, BlockOutput, DuplexSession, ItemOutput
from .state import StreamState

__all__ = [
    "STAGES",
    "Arm",
    "Backend",
    "BargeIn",
    "BlockInput",
    "BlockOutput",
    "DuplexSession",
    "IncrementalBackend",
    "ItemOutput",
    "LatencyReport",
    "ReprefillBackend",
    "RuntimeSetupError",
    "StageClock",
    "StreamState",
]
