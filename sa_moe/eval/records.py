"""What an evaluation records per episode: the timed script, the references and, per block, what
was heard, said and done (``sa-moe.episode/1``, CONVENTIONS "Files").

Every time is in seconds from the env's reset. Block ``k`` covers ``[t, t + block_seconds)``; the
words it says are stamped with its start ``t`` (where the layout's labels put an answer: the first
block after the one in which the user's speech ends), so a time in a record means the same at 1 s
and 0.48 s blocks. A scripted baseline's record has one block per control step.

The metric functions (``sa_moe.eval.metrics``) read only these plain records, so hand-made
records test them and any number can be traced to the episodes it came from.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from .errors import EvalError

FORMAT = "sa-moe.episode/1"
RUN_FORMAT = "sa-moe.eval-run/1"  # an evaluation's run.json (its plan)


@dataclass
class Speech:
    """One thing the user said: ``text`` from ``start`` to ``end`` seconds (``kind``: instruction,
    query, interrupt, utterance)."""

    text: str
    start: float
    end: float
    kind: str = "utterance"


@dataclass
class Reference:
    """What the model should say after speech ``reply_to`` (``text`` None: known only live, as a
    context question's answer, then in ``fields``); kind: answer | transcript | rejection |
    cancel."""

    text: str | None
    kind: str = "answer"
    reply_to: int = 0
    question: str | None = None


@dataclass
class Block:
    """One block: its start ``t`` [s]; ``said`` (words, '' when silent); ``acting`` (a real action
    chunk executed); ``cancelled`` (the arm held after "Action Cancelled"); ``eef`` (end-effector
    position at the block's end [m]); ``travel`` (end-effector path length during the block [m]);
    ``success`` (the task's goal held by the block's end); ``latency_ms`` per stage and
    ``realtime_factor`` (None for a baseline without a model)."""

    t: float
    said: str = ""
    acting: bool = False
    cancelled: bool = False
    heard: list[str] = field(default_factory=list)
    eef: list[float] | None = None
    travel: float = 0.0
    success: bool = False
    env_steps: int = 0
    problems: list[str] = field(default_factory=list)
    latency_ms: dict[str, float] = field(default_factory=dict)
    realtime_factor: float | None = None


@dataclass
class EvalEpisode:
    """One evaluated episode (see the module docstring).

    task: the evaluation task (``speech_manipulation``, ...); index: the episode's index in the
    run; seed: its initial-state seed; speech: the timed script; references: what should be said;
    fields: the task's metric fields plus what the evaluation measured live (a context question's
    accepted answers, ``vqa_accepted``); success: the goal reached within the step limit (None
    for tasks that do not act); chain_completed: subtasks completed in a row (CALVIN chains);
    error: why the episode crashed (it then counts as a failure); frames: the front camera per
    block, downsampled, for the report's GIF (``sa_moe.eval.gifs``; the first episodes of each
    task only, None otherwise).
    """

    task: str
    seed: int
    index: int = 0
    split: str = "test"
    block_seconds: float = 1.0
    speech: list[Speech] = field(default_factory=list)
    references: list[Reference] = field(default_factory=list)
    blocks: list[Block] = field(default_factory=list)
    fields: dict[str, Any] = field(default_factory=dict)
    policy: str = "model"
    experiment: str | None = None
    checkpoint: str | None = None
    env: str | None = None
    env_task: str | None = None
    suite: str | None = None
    mode: str = "default"
    prompt: str = "default"
    speaker: dict[str, Any] = field(default_factory=dict)
    success: bool | None = None
    chain_completed: int | None = None
    ended_by: str = ""
    env_steps: int = 0
    latency: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    wall_s: float = 0.0
    frames: dict[str, Any] | None = None
    speech_out: dict[str, Any] | None = None
    audio: Any = field(default=None, repr=False, compare=False)

    @property
    def key(self) -> tuple[str, int]:
        """(task, seed): what pairs the same episode across runs."""
        return (self.task, int(self.seed))

    @property
    def name(self) -> str:
        """``<task>-<index>``: the record's file stem."""
        return f"{self.task}-{self.index}"

    def to_json(self) -> dict[str, Any]:
        """The ``sa-moe.episode/1`` document."""
        doc = asdict(replace(self, audio=None))
        doc.pop("audio")
        return {"format": FORMAT, **doc}

    @classmethod
    def from_json(cls, doc: dict[str, Any], where: str = "episode") -> EvalEpisode:
        """Read a document written by ``to_json`` (an ``EvalError`` naming a wrong format)."""
        if doc.get("format") != FORMAT:
            raise EvalError(
                f"{where}: format {doc.get('format')!r} is not {FORMAT!r}; it was not written by "
                "sa-moe eval (or by an incompatible version): evaluate again into another out"
            )
        known = {f.name for f in fields(cls)} - {"audio"}
        kw = {k: v for k, v in doc.items() if k in known}
        kw["speech"] = [Speech(**s) for s in doc.get("speech", [])]
        kw["references"] = [Reference(**r) for r in doc.get("references", [])]
        kw["blocks"] = [Block(**b) for b in doc.get("blocks", [])]
        return cls(**kw)


def write_json_atomic(path: Path, doc: Any) -> None:
    """Write ``doc`` as JSON to ``path`` via a temporary file and ``os.replace``: a killed
    process leaves the old file or none, never half of one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=_plain))
    os.replace(tmp, path)


def _plain(x: Any) -> Any:
    """numpy scalars and arrays as JSON."""
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def read_episode(path: Path) -> EvalEpisode:
    """The record in ``path`` (an ``EvalError`` naming the file when it does not parse)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise EvalError(
            f"episode record {path}: cannot be read ({exc}); delete it and resume the evaluation"
        ) from None
    return EvalEpisode.from_json(doc, str(path))


def read_episodes(folder: Path) -> list[EvalEpisode]:
    """Every ``*.json`` record in ``folder``, in (task, index) order."""
    eps = [read_episode(p) for p in sorted(Path(folder).glob("*.json"))]
    return sorted(eps, key=lambda e: (e.task, e.index))
