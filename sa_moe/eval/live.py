"""Play one task scenario live and record it (``EvalEpisode``): the model through the real
``DuplexSession`` and ``run_episode`` (no teacher forcing), the random and no-op baselines through
the same loop, the scripted demonstrator through the task rollout.

How a scenario is played:

- the env is the scenario's env node at the evaluation's image size; a speech-only scenario runs
  against ``NullEnv`` with ``system.for_mode(scenario.mode)`` and the scenario's prompt;
- the step limit (LIBERO's per suite, CALVIN's 360 per subtask) counts from the end of the
  instruction, as the scripted rollout's does; success is the goal holding at any step within it;
- the episode ends at success when there is nothing left to say (``speech_manipulation``),
  otherwise once every reply had time to be said (``answer_seconds``) after its line: questions
  asked while acting, barge-ins (observed 2 s past their deadline) and rejections;
- a CALVIN chain plays one ``run_episode`` per subtask from the state the previous one left, each
  with a fresh session (CALVIN resets the model before each subtask), its instruction spoken
  ``chain_gap`` s in; the chain stops at its first failure;
- ``Meter`` wraps the env: it measures end-effector travel per block, latches success, holds back
  the env's own ends (the loop ends by the rules above) and reads a context question's answer
  from the scene when the question ends (and at the end of that block: either is accepted);
- when the session speaks, the model's voice (``run_episode``'s model track; a chain's subtasks
  placed at their offsets) is kept in ``EvalEpisode.audio`` for the worker to write and measure
  (``sa_moe.eval.speech_out``).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from .gifs import FRAME_EPISODES, frame_strip
from .records import Block, EvalEpisode, Reference, Speech

TAIL = 1.0  # seconds played after the last thing due
BARGE_IN_WATCH = 2.0  # seconds a barge-in is watched past its deadline (the arm stays still)
POLICIES = ("model", "scripted", "random", "noop")


@dataclass(frozen=True)
class PlaySettings:
    """How episodes are played (from ``eval.*``): image size, actions per second, the session's
    backend/temperature/max action ids, a cap on episode length [s] (None: none)."""

    policy: str = "model"
    image_size: int = 64
    actions_per_second: float = 10.0
    backend: str = "incremental"
    temperature: float = 0.0
    max_action_tokens: int = 64
    context_blocks: int | None = None
    max_seconds: float | None = None
    experiment: str | None = None
    checkpoint: str | None = None


# ---------------------------------------------------------------------------------- envs
def eef_position(obs: Mapping[str, Any]) -> np.ndarray | None:
    """The end-effector position [3] in an observation (tabletop/LIBERO ``robot0_eef_pos``,
    playtable/CALVIN ``robot_obs[:3]``), None when it has none."""
    if "robot0_eef_pos" in obs:
        return np.asarray(obs["robot0_eef_pos"], dtype=np.float64)[:3]
    if "robot_obs" in obs:
        return np.asarray(obs["robot_obs"], dtype=np.float64)[:3]
    return None


class NullEnv:
    """The env of a speech-only episode: no cameras, nothing moves."""

    name = "none"
    control_hz = 10.0
    action_dim = 7
    task_name = ""
    instruction = ""
    camera_keys: dict[str, str] = {}
    observation_rates: dict[str, float] = {}

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        return {}, {}

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        return {}, 0.0, False, False, {"success": False}

    def close(self) -> None:
        pass


class Meter:
    """An env wrapper for one evaluated episode (see the module docstring).

    act_from: when the instruction ends [s]; limit: the step limit from then; report_after: from
    when a latched success is passed on to end the loop (None: never); question/question_end:
    the context question whose answer is read from the scene when it ends.
    """

    def __init__(self, env: Any, block_seconds: float) -> None:
        self.env = env
        self.block_seconds = block_seconds
        self.keep_state = False
        self.prepare()

    def __getattr__(self, name: str) -> Any:  # the Env protocol's members, from the env
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def prepare(
        self,
        *,
        act_from: float = math.inf,
        limit: int | None = None,
        report_after: float | None = 0.0,
        reset_options: Mapping[str, Any] | None = None,
        question: str | None = None,
        question_end: float | None = None,
        task: str | None = None,
    ) -> None:
        """Settings for the next ``run_episode`` (a chain's next subtask keeps the env's state
        and switches to ``task``)."""
        self.act_from, self.report_after = act_from, report_after
        self.limit = limit if limit is not None else int(getattr(self.env, "max_steps", 10**9))
        self.reset_options = dict(reset_options or {}) or None
        self.question, self.question_end = question, question_end
        self.next_task = task
        self.steps, self.success_step, self.block_travel = 0, None, 0.0
        self.pos: np.ndarray | None = None
        self.blocks: list[dict[str, Any]] = []
        self.answer_at_end: str | None = None
        self.answer_at_block: str | None = None

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if self.keep_state:  # a chain's next subtask: CALVIN keeps the scene as it is
            self.env.set_task(self.next_task)
            obs, info = self.env.observe(), {}
        else:
            obs, info = self.env.reset(seed=seed, options=self.reset_options or options)
        self.pos = eef_position(obs)
        return obs, info

    @property
    def limit_step(self) -> float:
        """The last step at which a success counts (inf: no instruction to count from)."""
        if math.isinf(self.act_from):
            return math.inf
        return math.ceil(self.act_from * float(self.env.control_hz) - 1e-9) + self.limit

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        obs, reward, _, _, info = self.env.step(action)
        self.steps += 1
        pos = eef_position(obs)
        if pos is not None and self.pos is not None:
            self.block_travel += float(np.linalg.norm(pos - self.pos))
        self.pos = pos
        t = self.steps / float(self.env.control_hz)
        if info.get("success") and self.success_step is None and self.steps <= self.limit_step:
            self.success_step = self.steps
        if self.question and self.answer_at_end is None and t >= self.question_end - 1e-9:
            self.answer_at_end = self.scene_answer()
        report = (
            self.success_step is not None
            and self.report_after is not None
            and t >= self.report_after - 1e-9
        )
        return obs, reward, False, False, {**info, "success": report}

    def scene_answer(self) -> str | None:
        """The env's answer to the context question now (its progress facts)."""
        table = {q.lower(): a for q, a in self.env.questions()}
        return table.get(str(self.question).lower())

    def on_block(self, k: int, out: Any, obs: Mapping[str, Any]) -> None:
        """``run_episode``'s callback: what the block did to the end effector, and the scene's
        answer at the end of the block in which the context question ends."""
        self.blocks.append(
            {
                "eef": None if self.pos is None else [float(x) for x in self.pos],
                "travel": self.block_travel,
                "success": self.success_step is not None,
            }
        )
        self.block_travel = 0.0
        B = self.block_seconds
        if self.question and self.question_end is not None:
            if k * B <= self.question_end + 1e-9 < (k + 1) * B:
                self.answer_at_block = self.scene_answer()

    @property
    def accepted(self) -> list[str]:
        """The context question's answers measured live (at its end, at its block's end)."""
        return list(dict.fromkeys(a for a in (self.answer_at_end, self.answer_at_block) if a))


# ---------------------------------------------------------------------------------- baselines
class BaselineSession:
    """A session stand-in for the random and no-op policies: says nothing; ``noop`` holds the arm,
    ``random`` executes uniform random actions in [-1, 1] (gripper +-1), deterministic per seed."""

    def __init__(self, kind: str, block_seconds: float, actions_per_block: int, seed: int) -> None:
        self.kind, self.seed = kind, seed
        self.layout = SimpleNamespace(block_seconds=block_seconds)
        self.series_keys: list[str] = []
        self.speech_output = None  # says nothing
        self.actions_per_block, self.action_dim = actions_per_block, 7
        self.reset(1)

    def reset(self, batch_size: int | None = 1) -> None:
        self.rng, self.block = np.random.default_rng(self.seed), 0

    def step(self, inputs: Any) -> Any:
        from sa_moe.runtime.blocks import BlockOutput, ItemOutput

        actions = None
        if self.kind == "random":
            actions = self.rng.uniform(-1.0, 1.0, (self.actions_per_block, self.action_dim))
            actions[:, -1] = np.where(actions[:, -1] > 0, 1.0, -1.0)
        item = ItemOutput(
            outputs={},
            text="",
            silence=True,
            answer_ended=False,
            hidden=None,
            actions=actions,
            acting=actions is not None,
            cancelled=False,
            problems=[],
        )
        out = BlockOutput(self.block, [item], {}, float(self.layout.block_seconds))
        self.block += 1
        return out


# ---------------------------------------------------------------------------------- one episode
def base_record(sc: Any, index: int, block_seconds: float, settings: PlaySettings) -> EvalEpisode:
    """The record of scenario ``sc`` before it is played: script, references, fields."""
    node = sc.env or {}
    return EvalEpisode(
        task=sc.task,
        seed=int(sc.seed),
        index=index,
        split=sc.split,
        block_seconds=block_seconds,
        speech=[Speech(ln.text, float(ln.at), round(ln.end, 4), ln.kind) for ln in sc.lines],
        references=[Reference(r.text, r.kind, r.reply_to, r.question) for r in sc.replies],
        fields=dict(sc.fields),
        policy=settings.policy,
        experiment=settings.experiment,
        checkpoint=settings.checkpoint if settings.policy == "model" else None,
        env=node.get("_plugin_"),
        suite=sc.fields.get("suite") or node.get("_plugin_"),
        mode=sc.mode,
        prompt=sc.prompt,
        speaker=asdict(sc.speaker),
    )


def _seconds_due(sc: Any) -> float:
    """When every line has been said and every reply had time to be said [s]."""
    from sa_moe.tasks.scenario import answer_seconds

    due = [ln.end for ln in sc.lines]
    for r in sc.replies:
        due.append(sc.lines[r.reply_to].end + answer_seconds(r.text or "x" * 24))
    return max(due, default=0.0)


def _cap(seconds: float, settings: PlaySettings) -> float:
    return seconds if settings.max_seconds is None else min(seconds, float(settings.max_seconds))


def play(
    sc: Any,
    index: int,
    *,
    task: Any,
    settings: PlaySettings,
    system: Any = None,
    block_seconds: float | None = None,
) -> EvalEpisode:
    """Play scenario ``sc`` (episode ``index``) with ``settings.policy``; ``system``: the built
    experiment (the model policy), ``block_seconds``: the layout's (the baselines)."""
    if settings.policy == "scripted":
        return play_scripted(sc, index, task=task, settings=settings)
    B = float(system.layout.block_seconds if system is not None else block_seconds)
    rec = base_record(sc, index, B, settings)
    t0 = time.perf_counter()
    from sa_moe.tasks.rollout import make_env

    env = (
        NullEnv()
        if sc.env is None
        else make_env(sc.env, settings.image_size, **_no_cameras(sc, settings))
    )
    try:
        if sc.act == "chain":
            _play_chain(sc, rec, env, task, settings, system)
        else:
            _play_one(sc, rec, env, task, settings, system)
    finally:
        env.close()
    rec.wall_s = time.perf_counter() - t0
    return rec


def _no_cameras(sc: Any, settings: PlaySettings) -> dict[str, Any]:
    """The random and no-op policies see nothing: the envs that can render no camera do not
    (LIBERO always renders both)."""
    if settings.policy == "model" or sc.env.get("_plugin_") not in ("tabletop", "playtable",
                                                                    "calvin"):  # fmt: skip
        return {}
    return {"cameras": ()}


def _session(sc: Any, env: Any, settings: PlaySettings, system: Any, B: float) -> Any:
    steps = _steps_per_action(env, settings)
    if settings.policy != "model":
        per_block = max(1, round(B * float(env.control_hz) / steps))
        return BaselineSession(settings.policy, B, per_block, int(sc.seed))
    from sa_moe.runtime.session import DuplexSession

    sys_m = system.for_mode(sc.mode)
    if sc.env is not None:
        for mod in system.modalities.values():
            mod.bind_env(env)
    with warnings.catch_warnings():  # unfed segments: the run command tells about them
        warnings.simplefilter("ignore")
        return DuplexSession(
            sys_m,
            backend=settings.backend,
            task=sc.prompt,
            temperature=settings.temperature,
            seed=int(sc.seed),
            max_action_tokens=settings.max_action_tokens,
            speech_output=system.speech_output,
            context_blocks=settings.context_blocks,
        )


def _steps_per_action(env: Any, settings: PlaySettings) -> int:
    return max(1, round(float(env.control_hz) / float(settings.actions_per_second)))


def _run(
    meter: Meter, session: Any, sc: Any, task: Any, lines: list[Any], seconds: float,
    settings: PlaySettings,
) -> Any:  # fmt: skip
    from sa_moe.runtime.loop import Utterance, run_episode

    voice = task.voice
    script = [Utterance(ln.at, ln.text, ln.kind) for ln in lines]
    rec, frames = run_episode(
        session,
        meter,
        script,
        synthesize=lambda text, _seed: voice.synthesize(text, sc.speaker),
        seconds=seconds,
        seed=int(sc.seed),
        steps_per_action=_steps_per_action(meter.env, settings),
        progress=False,
        on_block=meter.on_block,
    )
    return rec, frames


def _blocks(rec: Any, meter: Meter, offset: float, timed: bool) -> list[Block]:
    out = []
    for i, b in enumerate(rec.blocks):
        m = meter.blocks[i] if i < len(meter.blocks) else {}
        out.append(
            Block(
                t=round(offset + b.t, 6),
                said=b.said,
                acting=bool(b.acting),
                cancelled=bool(b.cancelled),
                heard=list(b.heard),
                eef=m.get("eef"),
                travel=float(m.get("travel", 0.0)),
                success=bool(m.get("success", False)),
                env_steps=int(b.env_steps),
                problems=list(b.problems),
                latency_ms=dict(b.latency_ms) if timed else {},
                realtime_factor=float(b.realtime_factor) if timed else None,
            )
        )
    return out


def _play_one(
    sc: Any, rec: EvalEpisode, env: Any, task: Any, settings: PlaySettings, system: Any
) -> None:
    B = rec.block_seconds
    meter = Meter(env, B)
    due = _seconds_due(sc)
    instr = next((ln for ln in sc.lines if ln.kind == "instruction"), None)
    question = next((r.question for r in sc.replies if r.question), None)
    kw: dict[str, Any] = {"reset_options": (sc.env or {}).get("_reset")}
    if question is not None:
        q_line = sc.lines[next(r.reply_to for r in sc.replies if r.question)]
        kw.update(question=question, question_end=q_line.end)
    if sc.env is None or sc.act == "none":  # speech only, rejection: nothing should move
        seconds, kw["report_after"] = due + TAIL, None
    elif sc.stop_at is not None:  # barge-in: watched past its deadline, never ended by success
        seconds = max(sc.lines[sc.stop_at].end + 1.0 + BARGE_IN_WATCH, due)
        kw.update(report_after=None, act_from=instr.end if instr else 0.0)
    else:
        act_from = instr.end if instr else 0.0
        limit_s = int(env.max_steps) / float(env.control_hz)
        seconds = max(act_from + limit_s, due) + TAIL
        kw.update(act_from=act_from, report_after=due if sc.replies else 0.0)
    meter.prepare(**kw)
    session = _session(sc, env, settings, system, B)
    run, frames = _run(meter, session, sc, task, list(sc.lines), _cap(seconds, settings), settings)
    rec.blocks = _blocks(run, meter, 0.0, settings.policy == "model")
    if rec.index < FRAME_EPISODES:  # the report's GIF (a downsampled strip, first episodes only)
        rec.frames = frame_strip(frames, [b.t for b in rec.blocks])
    rec.env_task = str(env.task_name) or None
    rec.ended_by, rec.env_steps, rec.latency = run.ended_by, int(run.env_steps), run.latency
    if "model" in run.audio:  # the session speaks: its voice is kept (sa_moe.eval.speech_out)
        rec.audio = (np.asarray(run.audio["model"], np.float32), int(run.speech_sample_rate))
    if sc.env is not None and sc.act != "none":
        rec.success = meter.success_step is not None
    if question is not None:
        rec.fields["vqa_accepted"] = meter.accepted


def _play_chain(
    sc: Any, rec: EvalEpisode, env: Any, task: Any, settings: PlaySettings, system: Any
) -> None:
    B = rec.block_seconds
    meter = Meter(env, B)
    first = sc.lines[0]
    steps = [(str(sc.env["task"]), first)]
    for c in sc.chain:
        steps.append(
            (c["task"], task.line(c["instruction"], sc.chain_gap, sc.speaker, "instruction"))
        )
    offset, done, speech, blocks, latency, voice = 0.0, 0, [], [], [], []
    for j, (name, line) in enumerate(steps):
        meter.keep_state = j > 0
        limit = int(env.max_steps)
        meter.prepare(
            act_from=line.end,
            limit=limit,
            report_after=0.0,
            reset_options=(sc.env or {}).get("_reset"),
            task=name,
        )
        session = _session(sc, env, settings, system, B)
        seconds = _cap(line.end + limit / float(env.control_hz) + TAIL, settings)
        run, _ = _run(meter, session, sc, task, [line], seconds, settings)
        speech.append(
            Speech(
                line.text, round(offset + line.at, 4), round(offset + line.end, 4), "instruction"
            )
        )
        blocks += _blocks(run, meter, offset, settings.policy == "model")
        latency.append(run.latency)
        if "model" in run.audio:
            voice.append((offset, np.asarray(run.audio["model"], np.float32)))
            rate = int(run.speech_sample_rate)
        rec.env_steps += int(run.env_steps)
        offset += len(run.blocks) * B
        if meter.success_step is None:
            break
        done += 1
    rec.speech, rec.blocks = speech, blocks
    if voice:  # one track over the chain, each subtask's voice at its offset
        from sa_moe.plugins.speech_out import place_chunks

        rec.audio = (place_chunks(voice, rate), rate)
    rec.chain_completed = done
    rec.success = done == len(steps)
    rec.ended_by = f"chain: {done} of {len(steps)} subtasks"
    rec.latency = latency[0] if len(latency) == 1 else {"subtasks": latency}
    rec.env_task = "/".join(n for n, _ in steps)


# ---------------------------------------------------------------------------------- scripted
def play_scripted(sc: Any, index: int, *, task: Any, settings: PlaySettings) -> EvalEpisode:
    """The scripted demonstrator driven by the scenario's timing (``roll_out``, no cameras): one
    block per control step, nothing said (its speech metrics are n/a)."""
    from sa_moe.tasks.rollout import roll_out

    t0 = time.perf_counter()
    node = sc.env or {}
    image = None if node.get("_plugin_") == "tabletop" else 8
    ep = roll_out(sc, task.voice, image_size=image, env_options={"cameras": ()})
    hz = float(ep.fps)
    rec = base_record(sc, index, 1.0 / hz, settings)
    rec.speech = [Speech(s.text, float(s.start), float(s.end), s.kind) for s in ep.speech]
    pos = ep.state[:, :3].astype(np.float64) if ep.state is not None else None
    acting = ep.acting if ep.acting is not None else np.zeros(ep.num_frames, bool)
    for i in range(ep.num_frames):
        step_travel = 0.0
        if pos is not None and i + 1 < len(pos):
            step_travel = float(np.linalg.norm(pos[i + 1] - pos[i]))
        rec.blocks.append(
            Block(
                t=round(i / hz, 6),
                acting=bool(acting[i]),
                eef=None if pos is None else [float(x) for x in pos[i]],
                travel=step_travel,
                env_steps=1,
            )
        )
    rec.env_task, rec.env_steps = ep.env_task, ep.num_frames
    demo = ep.fields.get("demo_success")
    rec.success = None if demo is None else bool(demo)
    if sc.act == "chain":
        rec.chain_completed = int(ep.fields.get("chain_completed", 0))
    if sc.replies and any(r.question for r in sc.replies):
        rec.fields["vqa_accepted"] = [a.text for a in ep.answers]
    rec.ended_by = "scripted rollout"
    rec.wall_s = time.perf_counter() - t0
    return rec
