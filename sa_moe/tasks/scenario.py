"""What a task hands over: the timed spoken script, the replies and the env settings.

A ``Scenario`` is played live by evaluation (through the duplex session) and rolled out by the
scripted demonstrator for training (``sa_moe.tasks.rollout``). Times are seconds from the env's
reset.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sa_moe.errors import SaMoeError
from sa_moe.plugins.speech.tts import Speaker


class TaskError(SaMoeError, ValueError):
    """A task that cannot be configured or generated as asked (names it and the way out)."""


@dataclass
class Line:
    """One thing the user says: ``text`` at ``at`` seconds, lasting ``seconds``.

    kind: instruction | query | interrupt | utterance (``sa_moe.data.episode.SPEECH_KINDS``).
    """

    text: str
    at: float
    seconds: float
    kind: str = "utterance"

    @property
    def end(self) -> float:
        """When the speech ends [s]."""
        return self.at + self.seconds


@dataclass
class Reply:
    """What the model should say once line ``reply_to`` has ended.

    text: the answer, or None when it depends on the scene at that moment (context VQA: the
    rollout, or the live evaluator, asks the env's progress facts ``question``).
    kind: answer | transcript | rejection | cancel.
    """

    text: str | None
    kind: str = "answer"
    reply_to: int = 0
    question: str | None = None


@dataclass
class Scenario:
    """One interaction to play: env settings, the spoken script, the replies and metric fields.

    env: the env node (``{"_plugin_": "tabletop", "suite": "long", "task": 3, ...}``) or None for
    speech-only tasks; mode/prompt: the layout mode and system prompt key; act: ``none`` (no
    motion), ``demonstrate`` (the task's motion after the instruction) or ``chain`` (a chain of
    subtasks); chain: the later instructions of a chain, each spoken ``chain_gap`` seconds after
    the previous subtask succeeded; stop_at: the motion stops when this line ends (barge-in);
    seconds: the least length of the episode; fields: the task's references and metric fields.
    """

    task: str
    split: str
    seed: int
    speaker: Speaker
    lines: list[Line]
    replies: list[Reply] = field(default_factory=list)
    env: dict[str, Any] | None = None
    mode: str = "default"
    prompt: str = "default"
    act: str = "none"
    chain: list[dict[str, str]] = field(default_factory=list)
    chain_gap: float = 0.5
    stop_at: int | None = None
    seconds: float = 0.0
    fields: dict[str, Any] = field(default_factory=dict)

    @property
    def instruction(self) -> str:
        """The first instruction spoken ('' when none)."""
        return next((ln.text for ln in self.lines if ln.kind == "instruction"), "")


def answer_seconds(text: str) -> float:
    """A generous bound on how long an answer takes to say in blocks of text ids [s]:
    8 ids per 1 s block (4 per 0.48 s) and about 3.5 characters per id, plus its end block."""
    return 1.0 + len(text) / 24.0 + 1.0
