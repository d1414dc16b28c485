"""Barge-in as a small named-state machine (one per batch item).

The model decides; the session carries it out. Once the model says the cancel phrase ("Action
Cancelled") the arm is held: it waits for the user to fall silent, then for new speech, and the
end of that speech releases the arm (the new instruction is the model's to act on).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

CANCEL_PHRASE = "action cancelled"


class Arm(Enum):
    """FREE: actions are executed; the HELD_* states hold the arm."""

    FREE = "free"
    HELD_WAIT_SILENCE = "held, waiting for the user to fall silent"
    HELD_WAIT_SPEECH = "held, waiting for new speech"
    HELD_SPEECH = "held, new speech under way"


@dataclass
class BargeIn:
    """The arm's state and the answer said so far (to spot a newly said cancel phrase)."""

    arm: Arm = Arm.FREE
    answer: str = ""

    @property
    def held(self) -> bool:
        return self.arm is not Arm.FREE

    def step(self, said: str, answer_ended: bool, user_speaking: bool, phrase: str) -> Arm:
        """Advance one block: ``said`` this block, the answer ended, the user is speaking."""
        before = _count(self.answer, phrase)
        if said:
            self.answer = f"{self.answer} {said}".strip()
        if _count(self.answer, phrase) > before:
            self.arm = Arm.HELD_WAIT_SILENCE
        elif self.arm is Arm.HELD_WAIT_SILENCE and not user_speaking:
            self.arm = Arm.HELD_WAIT_SPEECH
        elif self.arm is Arm.HELD_WAIT_SPEECH and user_speaking:
            self.arm = Arm.HELD_SPEECH
        elif self.arm is Arm.HELD_SPEECH and not user_speaking:
            self.arm = Arm.FREE
        if answer_ended:
            self.answer = ""
        return self.arm


def _count(answer: str, phrase: str) -> int:
    return " ".join(answer.lower().split()).count(phrase)
