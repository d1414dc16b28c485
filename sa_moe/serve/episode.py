"""One visitor's live episode: a ``DuplexSession`` and its env, stepped one block at a time.

``sa_moe.runtime.loop.run_episode`` plays a script that is known in advance; a visitor's speech
arrives while the episode runs, so the loop's block body is split here into ``model_step`` (the
session hears the block and answers: words, actions, the model's voice) and ``env_step`` (the
actions run in the simulator at its rate, the gripper held between chunks as the loop holds it).
The answer leaves before the simulator steps. ``record`` gives the same ``EpisodeRecord`` and
frames as ``run_episode``, so ``write_outputs`` writes the same ``episode.json``, timeline, GIF,
WAVs and ``episode.mp4`` as ``sa-moe run``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sa_moe.runtime.latency import LatencyReport
from sa_moe.runtime.loop import BlockRecord, EpisodeRecord, Utterance
from sa_moe.runtime.session import BlockInput, BlockOutput, DuplexSession, ItemOutput

SAMPLE_RATE = 16_000


@dataclass
class ModelStep:
    """What the model did in one block: the session's output, its first item and the voice."""

    out: BlockOutput
    item: ItemOutput
    wave: np.ndarray | None
    speech_ms: float
    seconds: float


@dataclass
class EnvStep:
    """What the simulator did in one block."""

    steps: int = 0
    success: bool = False
    terminated: bool = False
    truncated: bool = False
    error: str | None = None
    seconds: float = 0.0
    cameras: dict[str, np.ndarray] = field(default_factory=dict)


class LiveEpisode:
    """A session and an env played block by block as the visitor's audio arrives.

    steps_per_action: simulator steps each model action is held for (as ``run_episode``).
    max_blocks: the episode's length limit (a record in memory grows with every block).
    experiment, checkpoint: what the record names (``sa-moe run``'s labels: ``none`` = untrained).
    """

    def __init__(
        self,
        session: DuplexSession,
        env: Any,
        *,
        steps_per_action: int,
        max_blocks: int,
        experiment: str = "",
        checkpoint: str = "none",
    ) -> None:
        self.session, self.env = session, env
        self.experiment, self.checkpoint = str(experiment), str(checkpoint)
        self.steps_per_action, self.max_blocks = max(1, int(steps_per_action)), int(max_blocks)
        self.block_s = float(session.layout.block_seconds)
        self.block_n = int(round(self.block_s * SAMPLE_RATE))
        voice = session.speech_output
        streaming = callable(getattr(voice, "step", None)) and callable(
            getattr(voice, "backlog", None)
        )
        self.voice_out = voice if streaming else None
        self.speech_rate = int(getattr(voice, "sample_rate", SAMPLE_RATE)) if voice else 0
        self.seed = 0
        self.ended_by = ""
        self.rec = EpisodeRecord(env="", task="", instruction="", script=[])

    # ---- lifecycle ---------------------------------------------------------------------------
    def reset(self, seed: int, env: Any | None = None) -> dict[str, np.ndarray]:
        """Start a new episode (on ``env`` when given: the old one is closed); returns the
        cameras of the first observation (role -> frame)."""
        if env is not None and env is not self.env:
            self.env.close()
            self.env = env
        self.seed = int(seed)
        env = self.env
        self.obs, _ = env.reset(seed=self.seed)
        self.collected = {k: [np.asarray(self.obs[k])] for k in self.session.series_keys
                          if k in self.obs}  # fmt: skip
        self.hold_steps = max(
            1, round(self.block_s * float(env.control_hz) / self.steps_per_action)
        )
        self.gripper = float(getattr(env, "gripper_command", getattr(env, "gripper_open", -1.0)))
        self.session.reset(1)
        if self.voice_out is not None:
            self.voice_out.start(1, block_seconds=self.block_s)
        self.rec = EpisodeRecord(
            env=env.name, task=env.task_name, instruction=env.instruction, script=[],
            suite=getattr(env, "suite", None), seed=self.seed,
            experiment=self.experiment, checkpoint=self.checkpoint,
        )  # fmt: skip
        self.outputs: list[BlockOutput] = []
        self.frames: list[np.ndarray] = []
        self.user: list[np.ndarray] = []
        self.spoken: list[tuple[float, np.ndarray]] = []
        self.ended_by = ""
        return self.cameras()

    def cameras(self) -> dict[str, np.ndarray]:
        """Camera role (front, wrist) -> the latest frame."""
        keys = self.env.camera_keys
        return {role: np.asarray(self.obs[k]) for role, k in keys.items() if k in self.obs}

    @property
    def block(self) -> int:
        """The index of the next block."""
        return len(self.rec.blocks)

    @property
    def ended(self) -> bool:
        return bool(self.ended_by)

    # ---- one block ---------------------------------------------------------------------------
    def model_step(self, chunk: np.ndarray) -> ModelStep:
        """The session hears ``chunk`` (float32 ``[block samples]`` at 16 kHz) with the current
        observations and answers."""
        t0 = time.perf_counter()
        obs = dict(self.obs)
        for key, parts in self.collected.items():
            obs[key] = np.concatenate(parts, axis=0)
        self.collected = {key: [] for key in self.collected}
        out = self.session.step(BlockInput(np.asarray(chunk, dtype=np.float32), obs))
        self.outputs.append(out)
        self.user.append(np.asarray(chunk, dtype=np.float32))
        item = out.items[0]
        wave, vo = item.audio, self.voice_out
        if wave is None and vo is not None and vo.backlog(0):
            wave = vo.step(None)  # a block of silence speaks the carried backlog
        spoke = vo is not None and wave is not None
        if wave is not None and len(wave):
            wave = np.asarray(wave, dtype=np.float32)
            self.spoken.append(((len(self.outputs)) * self.block_s, wave))
        else:
            wave = None
        speech_ms = vo.reports[0].seconds * 1e3 if spoke else 0.0
        return ModelStep(out, item, wave, speech_ms, time.perf_counter() - t0)

    def env_step(self, item: ItemOutput) -> EnvStep:
        """Run the block's actions (or a hold) in the simulator."""
        t0 = time.perf_counter()
        env, res = self.env, EnvStep()
        actions = item.actions
        if actions is None:  # hold: no motion, the gripper as it was (7-D delta convention)
            actions = np.zeros((self.hold_steps, env.action_dim))
            actions[:, -1] = self.gripper
        try:
            for a in actions:
                self.gripper = float(a[-1])
                for _ in range(self.steps_per_action):
                    self.obs, _, res.terminated, res.truncated, info = env.step(a)
                    for key in self.collected:
                        self.collected[key].append(np.asarray(self.obs[key]))
                    res.steps += 1
                    res.success = res.success or bool(info.get("success"))
                    if res.terminated or res.truncated:
                        break
                if res.success or res.terminated or res.truncated:
                    break
        except Exception as exc:  # noqa: BLE001 - a simulator fault ends this episode, recorded
            res.error = (
                f"env error at step {self.rec.env_steps + res.steps}: {type(exc).__name__}: {exc}"
            )
        res.cameras = self.cameras()
        res.seconds = time.perf_counter() - t0
        return res

    def finish_block(
        self, model: ModelStep, env: EnvStep, heard: list[str], problems: list[str]
    ) -> BlockRecord:
        """Record the block (as ``run_episode`` does) and end the episode where the loop would."""
        k, item, out, vo = self.block, model.item, model.out, self.voice_out
        front = env.cameras.get("front")
        if front is not None:
            self.frames.append(front)
        self.rec.env_steps += env.steps
        rec = BlockRecord(
            block=k,
            t=k * self.block_s,
            heard=list(heard),
            said=item.text,
            silence=item.silence,
            acting=item.acting,
            cancelled=item.cancelled,
            env_steps=env.steps,
            success=env.success,
            problems=item.problems + problems + ([env.error] if env.error else []),
            latency_ms={s: v * 1e3 for s, v in out.timings.items()},
            realtime_factor=out.realtime_factor,
            speech_backlog=vo.backlog(0) if vo is not None else 0,
            speech_ms=model.speech_ms,
        )
        self.rec.blocks.append(rec)
        self.rec.malformed_blocks += bool(item.problems)
        if env.error is not None:
            self.ended_by = "env_error"
        elif env.success:
            self.rec.success, self.ended_by = True, "success"
        elif env.terminated or env.truncated:
            self.ended_by = "step_limit" if env.truncated else "terminated"
        elif self.block >= self.max_blocks:
            self.ended_by = "length_limit"
        return rec

    def set_heard(self, blocks: range, text: str, at: float, kind: str) -> None:
        """What the visitor said over ``blocks`` (typed words, or the ASR's transcript of an
        utterance), in the record's heard words and script."""
        for b in self.rec.blocks[blocks.start : blocks.stop]:
            b.heard = [h for h in b.heard if h != UNTRANSCRIBED] + [text]
        self.rec.script.append(Utterance(at, text, kind))

    # ---- the record --------------------------------------------------------------------------
    def record(self, extra_latency: dict[str, Any] | None = None) -> tuple[EpisodeRecord, list]:
        """A copy of the episode so far as ``run_episode`` returns it (record, front frames)."""
        rec = replace(self.rec, blocks=[replace(b) for b in self.rec.blocks],
                      script=sorted(self.rec.script, key=lambda u: u.at))  # fmt: skip
        rec.ended_by = self.ended_by or "visitor"
        if self.outputs:
            rec.latency = LatencyReport.from_outputs(self.outputs).summary()
        rec.latency.update(extra_latency or {})
        user = np.concatenate(self.user) if self.user else np.zeros(0, np.float32)
        rec.audio = {"user": user}
        if self.session.speech_output is not None:
            from sa_moe.plugins.speech_out import place_chunks

            # what was spoken so far (a save mid-episode leaves the voice's backlog queued)
            rec.speech_sample_rate = self.speech_rate
            rec.audio["model"] = place_chunks(list(self.spoken), self.speech_rate)
        return rec, list(self.frames)

    def close(self) -> None:
        self.env.close()


#: the heard words of a block with speech that no ASR has transcribed (yet)
UNTRANSCRIBED = "<speech>"
