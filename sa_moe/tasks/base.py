"""The task interface: ``scenario`` for live evaluation, ``episode`` for training data.

A task plugin (registered through ``sa_moe_register_tasks``) is a ``Task`` subclass. Its
``scenario(seed, split, speaker=None)`` returns a ``Scenario``: the env settings, the timed spoken
script, what the model should answer and the task's metric fields, which evaluation plays live
through the duplex session. ``episode(...)`` is that scenario rolled out by the env's scripted
demonstrator (``sa_moe.tasks.rollout``), a ``RecordedEpisode`` for training.

Times in a scenario are seconds from the env's reset. Utterance times are concrete (the speech is
synthesised to measure it) except for a chain's later instructions, which are spoken once the
previous subtask has succeeded (``Scenario.chain``).
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sa_moe.data.episode import RecordedEpisode
from sa_moe.plugins.speech.tts import Speaker
from sa_moe.tasks import splits
from sa_moe.tasks.rollout import roll_out
from sa_moe.tasks.scenario import Line, Scenario, TaskError


class Task:
    """Base class of task plugins (subclass; set ``name`` and implement ``scenario``).

    voice: the user's voice (``EspeakSynthesizer``-like: ``synthesize(text, speaker)`` ->
    float32 [samples] at 16 kHz); envs: which simulators the task runs on (empty: speech only);
    refused_envs: envs it cannot run on, each with the reason.
    Constructor keywords are the task's parameters from the config (``data.params.<task>``).
    """

    name: ClassVar[str] = ""
    envs: ClassVar[tuple[str, ...]] = ()
    description: ClassVar[str] = ""
    #: env -> why the task cannot run there (said when an evaluation on that env names it)
    refused_envs: ClassVar[dict[str, str]] = {}

    def __init__(self, voice: Any = None, *, env: str | None = None, **params: Any) -> None:
        if voice is None:
            from sa_moe.plugins.speech.tts import EspeakSynthesizer

            voice = EspeakSynthesizer()
        self.voice = voice
        if env is None:
            env = self.envs[0] if self.envs else None
        if env is not None and env not in self.envs:
            raise TaskError(
                f"task {self.name!r} does not run on env {env!r}; it runs on "
                f"{', '.join(self.envs) or 'no env (speech only)'}"
            )
        self.env = env
        self.params = dict(params)
        self.configure(**params)

    def configure(self, **params: Any) -> None:
        """Read the task's parameters (default: none; unknown ones are an error)."""
        if params:
            raise TaskError(
                f"task {self.name!r} takes no parameters, got {sorted(params)}; remove them"
            )

    # ------------------------------------------------------------------ helpers
    def rng(self, split: str, seed: int) -> random.Random:
        """The task's random source for one episode (deterministic in task, split and seed)."""
        return random.Random(f"{self.name}:{split}:{seed}")

    def line(self, text: str, at: float, speaker: Speaker, kind: str) -> Line:
        """A ``Line`` whose length is that of ``text`` spoken by ``speaker``."""
        n = len(self.voice.synthesize(text, speaker))
        return Line(text=text, at=round(float(at), 3), seconds=n / 16000.0, kind=kind)

    # ------------------------------------------------------------------ the interface
    def scenario(self, seed: int, split: str, speaker: Speaker | None = None) -> Scenario:
        """The scenario of the episode with ``seed`` in ``split``."""
        raise NotImplementedError

    def scenario_for(
        self, index: int, split: str, seed_offset: int = 0, speaker: Speaker | None = None
    ) -> Scenario:
        """Episode ``index`` of ``split``: its seed is ``splits.episode_seed(...)``."""
        seed = splits.episode_seed(split, index, seed_offset)
        return self.scenario(seed, split, speaker)

    def episode(
        self,
        seed: int,
        split: str,
        speaker: Speaker | None = None,
        *,
        image_size: int = 64,
        env_options: Mapping[str, Any] | None = None,
    ) -> RecordedEpisode:
        """The scenario rolled out by the scripted demonstrator (speech-only: just the audio)."""
        sc = self.scenario(seed, split, speaker)
        return roll_out(sc, self.voice, image_size=image_size, env_options=env_options)

    def speaker(self, split: str, seed: int, speaker: Speaker | None) -> Speaker:
        """The given speaker, else the split's speaker for ``seed``."""
        splits.check_split(split, allow_unseen=True)
        return speaker if speaker is not None else splits.speaker(split, seed)


def pick(rng: random.Random, items: list[Any] | tuple[Any, ...], what: str) -> Any:
    """One item of ``items`` (a ``TaskError`` naming ``what`` when there is none)."""
    if not items:
        raise TaskError(f"no {what} to choose from")
    return items[rng.randrange(len(items))]


def np_rng(rng: random.Random) -> np.random.Generator:
    """A numpy generator seeded from ``rng`` (for env helpers that take one)."""
    return np.random.default_rng(rng.randrange(2**63))
