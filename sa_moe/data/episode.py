"""One recorded interaction, with no time-block layout: what datasets store and tasks produce.

A ``RecordedEpisode`` holds the user's audio channel (16 kHz, the whole episode), the camera
frames, proprio state, other observation series and actions at the env's control rate (``fps``),
the user's utterances with their times, the answers with the time they may start, and the task's
metric fields. Times are seconds from the episode start (the env's reset). Cutting into blocks,
8/4-id text chunks and mapping into an expert's vocabulary happen at load time
(``sa_moe.data.timeline``), so the 1 s and 0.48 s layouts, the dense model and the encoder swap
all train on the same episodes.

Conventions:

- frame ``t`` is the observation at ``t / fps`` seconds, *before* ``actions[t]`` is applied;
- ``acting[t]`` is True where ``actions[t]`` is the demonstrator's (False: a hold, no motion);
- ``frames`` and ``observations`` are keyed by the env's own observation keys
  (``agentview_image``, ``robot0_gripper_force_torque``); ``cameras`` maps camera roles
  (``front``, ``wrist``) to those keys;
- an answer's ``start`` is the end of the speech it answers (the first block after the block
  that holds that time is where its text starts, as ``text_blocks`` places it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sa_moe.errors import SaMoeError

SAMPLE_RATE = 16000
#: the speech kinds on the user's channel
SPEECH_KINDS = ("instruction", "query", "interrupt", "utterance")
#: the answer kinds (what the model says)
ANSWER_KINDS = ("answer", "transcript", "rejection", "cancel")


class EpisodeError(SaMoeError, ValueError):
    """An episode whose parts do not agree (names the part, the values and the fix)."""


@dataclass
class Speech:
    """One utterance on the user's channel: ``text`` from ``start`` to ``end`` seconds.

    kind: instruction | query | interrupt | utterance; speaker: the espeak ``Speaker`` fields
    (or ``{"name": ...}`` for imported/recorded speech).
    """

    text: str
    start: float
    end: float
    kind: str = "utterance"
    speaker: dict[str, Any] = field(default_factory=dict)


@dataclass
class Answer:
    """What the model should say: ``text``, starting once the speech ``reply_to`` has ended.

    start: seconds (the end of that speech); kind: answer | transcript | rejection | cancel.
    """

    text: str
    start: float
    kind: str = "answer"
    reply_to: int = 0


@dataclass
class RecordedEpisode:
    """One interaction on disk (see the module docstring for the conventions).

    audio: float32 [samples] at ``sample_rate``; frames: key -> uint8 [T, H, W, 3];
    state: float32 [T, S] or None; observations: key -> float32 [T, ...] (series such as a
    force/torque reading per step); actions: float32 [T, D] or None; acting: bool [T] or None.
    mode: the layout mode (``default`` or ``speech_only``); prompt: the system prompt key
    (``default``, ``asr``, ``qa``). fields: the task's metric fields (reference transcript,
    accepted answers, defect kind, interruption time, ...), JSON-serialisable.
    """

    task: str
    split: str
    seed: int
    duration: float
    audio: np.ndarray
    speech: list[Speech] = field(default_factory=list)
    answers: list[Answer] = field(default_factory=list)
    mode: str = "default"
    prompt: str = "default"
    env: str | None = None
    env_task: str | None = None
    instruction: str = ""
    fps: float = 0.0
    frames: dict[str, np.ndarray] = field(default_factory=dict)
    cameras: dict[str, str] = field(default_factory=dict)
    state: np.ndarray | None = None
    observations: dict[str, np.ndarray] = field(default_factory=dict)
    actions: np.ndarray | None = None
    acting: np.ndarray | None = None
    fields: dict[str, Any] = field(default_factory=dict)
    sample_rate: int = SAMPLE_RATE

    # ---------------------------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        """T: control steps recorded (0 for speech-only episodes)."""
        if self.actions is not None:
            return int(len(self.actions))
        return int(len(next(iter(self.frames.values())))) if self.frames else 0

    def meta(self) -> dict[str, Any]:
        """Everything but the arrays, JSON-serialisable (what the episodes table stores)."""
        return {
            "task": self.task,
            "split": self.split,
            "seed": int(self.seed),
            "duration": float(self.duration),
            "mode": self.mode,
            "prompt": self.prompt,
            "env": self.env,
            "env_task": self.env_task,
            "instruction": self.instruction,
            "fps": float(self.fps),
            "cameras": dict(self.cameras),
            "speech": [asdict(s) for s in self.speech],
            "answers": [asdict(a) for a in self.answers],
            "fields": self.fields,
            "sample_rate": int(self.sample_rate),
        }

    def validate(self) -> RecordedEpisode:
        """Raise ``EpisodeError`` naming the first part that disagrees; returns self."""
        where = f"episode {self.task}/{self.split}/seed {self.seed}"
        a = np.asarray(self.audio)
        if a.ndim != 1 or a.dtype != np.float32:
            raise EpisodeError(
                f"{where}: audio must be float32 [samples] (mono), got {a.dtype} {a.shape}"
            )
        if self.duration <= 0:
            raise EpisodeError(f"{where}: duration must be > 0 s, got {self.duration}")
        if len(a) > round(self.duration * self.sample_rate) + 1:
            raise EpisodeError(
                f"{where}: {len(a)} audio samples ({len(a) / self.sample_rate:.2f} s) exceed "
                f"the duration {self.duration:.2f} s"
            )
        for i, s in enumerate(self.speech):
            if s.kind not in SPEECH_KINDS:
                raise EpisodeError(f"{where}: speech {i} kind {s.kind!r} not in {SPEECH_KINDS}")
            if not 0 <= s.start <= s.end <= self.duration + 1e-6:
                raise EpisodeError(
                    f"{where}: speech {i} spans {s.start:.3f}..{s.end:.3f} s, outside "
                    f"0..{self.duration:.3f} s"
                )
        for i, ans in enumerate(self.answers):
            if ans.kind not in ANSWER_KINDS:
                raise EpisodeError(f"{where}: answer {i} kind {ans.kind!r} not in {ANSWER_KINDS}")
            if not 0 <= ans.reply_to < len(self.speech):
                raise EpisodeError(
                    f"{where}: answer {i} replies to speech {ans.reply_to}, but there are "
                    f"{len(self.speech)}"
                )
            if not ans.text.strip():
                raise EpisodeError(f"{where}: answer {i} is empty")
        T = self.num_frames
        if T:
            if self.fps <= 0:
                raise EpisodeError(f"{where}: {T} frames but fps={self.fps}; set the control rate")
            for name, arr in [*self.frames.items(), *self.observations.items()]:
                if len(arr) != T:
                    raise EpisodeError(f"{where}: {name!r} has {len(arr)} steps, actions {T}")
            for name, arr in self.frames.items():
                if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[-1] != 3:
                    raise EpisodeError(
                        f"{where}: frames {name!r} must be uint8 [T, H, W, 3], got "
                        f"{arr.dtype} {arr.shape}"
                    )
            for role, key in self.cameras.items():
                if key not in self.frames:
                    raise EpisodeError(
                        f"{where}: camera {role!r} names {key!r}, not among the frames "
                        f"{sorted(self.frames)}"
                    )
            if self.state is not None and len(self.state) != T:
                raise EpisodeError(f"{where}: state has {len(self.state)} steps, actions {T}")
            if self.acting is not None and len(self.acting) != T:
                raise EpisodeError(f"{where}: acting has {len(self.acting)} steps, actions {T}")
        return self
