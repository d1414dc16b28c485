"""A ``Scenario`` rolled out into a ``RecordedEpisode`` by the env's scripted demonstrator.

The env runs at its control rate from reset (t = 0). Until the instruction has been spoken the
arm holds (the no-op: no motion, gripper open). From the end of the instruction the scripted
demonstrator acts, until the subtask succeeds, the env's step limit is reached, or the line a
barge-in names (``Scenario.stop_at``) ends: from then on the arm holds with the gripper as it was.
A chain speaks its next instruction ``chain_gap`` seconds after each success and acts again once
it has been said. A context question's reply is the env's progress fact at the moment the
question ends. The episode ends a tail after the last speech, the last reply's text and the
motion, so every answer fits at any block length.

Each step records the observation before its action: the frames of every camera the env renders
(by the env's observation keys), the proprio state, the other observation arrays, the action and
whether it was the demonstrator's.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from sa_moe.data.episode import Answer, RecordedEpisode, Speech
from sa_moe.plugins.speech.audio import SAMPLE_RATE
from sa_moe.tasks.scenario import Line, Reply, Scenario, TaskError, answer_seconds

TAIL = 1.0  # seconds after the last event


def make_env(node: Mapping[str, Any], image_size: int, **options: Any) -> Any:
    """The env a scenario names (``{"_plugin_": name, **kwargs}``), rendering at ``image_size``."""
    from sa_moe.plugins.envs import make

    kwargs = {k: v for k, v in node.items() if k != "_plugin_" and not k.startswith("_")}
    kwargs.update(options)
    return make(str(node["_plugin_"]), image_size=image_size, **kwargs)


def state_vector(env_name: str, obs: Mapping[str, Any]) -> np.ndarray | None:
    """The proprio state LeRobot ports store as ``observation.state``.

    tabletop: LIBERO's 8 (eef position 3, eef axis-angle 3, gripper qpos 2); playtable: CALVIN's
    ``robot_obs`` (15); other envs: None.
    """
    if "robot0_eef_pos" in obs:
        from scipy.spatial.transform import Rotation

        w, x, y, z = np.asarray(obs["robot0_eef_quat"], dtype=np.float64)
        rotvec = Rotation.from_quat([x, y, z, w]).as_rotvec()
        return np.concatenate([obs["robot0_eef_pos"], rotvec, obs["robot0_gripper_qpos"]]).astype(
            np.float32
        )
    if "robot_obs" in obs:
        return np.asarray(obs["robot_obs"], dtype=np.float32)
    return None


def place_lines(lines: list[Line], speaker: Any, voice: Any, seconds: float) -> np.ndarray:
    """The user's channel: float32 [seconds * 16 kHz] with each line's speech at its time."""
    n = int(round(seconds * SAMPLE_RATE))
    audio = np.zeros(n, dtype=np.float32)
    for ln in lines:
        wav = np.asarray(voice.synthesize(ln.text, speaker), dtype=np.float32)
        start = int(round(ln.at * SAMPLE_RATE))
        seg = wav[: max(0, n - start)]
        audio[start : start + len(seg)] = seg
    return audio


def _speech(lines: list[Line], speaker: Any) -> list[Speech]:
    from dataclasses import asdict

    who = asdict(speaker)
    return [Speech(ln.text, ln.at, round(ln.end, 4), ln.kind, who) for ln in lines]


def _answers(replies: list[Reply], lines: list[Line], texts: dict[int, str]) -> list[Answer]:
    out = []
    for i, r in enumerate(replies):
        text = r.text if r.text is not None else texts.get(i)
        if text is None:
            raise TaskError(f"reply {i} ({r.question!r}) got no answer during the rollout")
        out.append(Answer(text, round(lines[r.reply_to].end, 4), r.kind, r.reply_to))
    return out


def fact_answer(env: Any, question: str) -> str:
    """The env's answer to a progress question now, as the model should say it."""
    table = dict(env.questions())
    if question not in table:
        raise TaskError(f"env {env.name}: no progress question {question!r}; it has {list(table)}")
    words = table[question].replace("the gripper", "my gripper")
    return words[:1].upper() + words[1:] + "."


def roll_out(
    sc: Scenario,
    voice: Any,
    *,
    image_size: int = 64,
    env_options: Mapping[str, Any] | None = None,
) -> RecordedEpisode:
    """Roll ``sc`` out into an episode (see the module docstring)."""
    lines = list(sc.lines)
    if sc.env is None:
        return _speech_only(sc, voice, lines)
    env = make_env(sc.env, image_size, **dict(env_options or {}))
    try:
        return _with_env(sc, voice, env, lines)
    finally:
        env.close()


def _speech_only(sc: Scenario, voice: Any, lines: list[Line]) -> RecordedEpisode:
    answers = _answers(sc.replies, lines, {})
    end = max([ln.end for ln in lines] + [a.start + answer_seconds(a.text) for a in answers])
    duration = round(max(end + TAIL, sc.seconds), 2)
    return RecordedEpisode(
        task=sc.task,
        split=sc.split,
        seed=sc.seed,
        duration=duration,
        audio=place_lines(lines, sc.speaker, voice, duration),
        speech=_speech(lines, sc.speaker),
        answers=answers,
        mode=sc.mode,
        prompt=sc.prompt,
        instruction=sc.instruction,
        fields=dict(sc.fields),
    ).validate()


def _with_env(sc: Scenario, voice: Any, env: Any, lines: list[Line]) -> RecordedEpisode:
    hz = float(env.control_hz)
    open_grip = float(getattr(env, "gripper_open", -1.0))
    reset_opts = dict(sc.env.get("_reset", {}) if sc.env else {})
    obs, _ = env.reset(seed=sc.seed, options=reset_opts or None)
    # hold as the reset left the gripper (a start state may have a block in the hand)
    open_grip = float(getattr(env, "gripper_command", open_grip))
    cams = dict(env.camera_keys)
    demo = env.scripted_demonstrator(action_repeat=1) if sc.act != "none" else None
    chain = [dict(c) for c in sc.chain]
    instr = next((ln for ln in lines if ln.kind == "instruction"), None)
    act_from = instr.end if (instr is not None and demo is not None) else float("inf")
    stop_time = lines[sc.stop_at].end if sc.stop_at is not None else float("inf")
    limit = int(getattr(env, "max_steps", 10_000))
    frames: dict[str, list[np.ndarray]] = {k: [] for k in cams.values()}
    series: dict[str, list[np.ndarray]] = {}
    states, actions, acting = [], [], []
    pending = {i: r for i, r in enumerate(sc.replies) if r.text is None}
    texts: dict[int, str] = {}
    grip, motion_steps, successes, motion_done = open_grip, 0, 0, demo is None
    results: list[bool] = []
    motion_end = 0.0
    step = 0
    while True:
        t = step / hz
        for i, r in list(pending.items()):  # a progress question: the facts when it ends
            if t >= lines[r.reply_to].end:
                texts[i] = fact_answer(env, str(r.question))
                del pending[i]
        ends = [ln.end for ln in lines] + [
            lines[r.reply_to].end + answer_seconds(r.text or texts.get(i, "x" * 24))
            for i, r in enumerate(sc.replies)
        ]
        if (
            motion_done
            and not pending
            and not chain
            and t >= max([*ends, motion_end, sc.seconds]) + TAIL
        ):
            break
        for key in cams.values():
            frames[key].append(np.asarray(obs[key]))
        for key, v in obs.items():
            if key not in frames and isinstance(v, np.ndarray) and v.dtype != np.uint8:
                series.setdefault(key, []).append(np.asarray(v, dtype=np.float32))
        states.append(state_vector(env.name, obs))
        moving = not motion_done and act_from <= t < stop_time
        if moving:
            a = np.asarray(demo(obs), dtype=np.float64)
            grip = float(a[-1])
        else:
            a = np.zeros(int(env.action_dim))
            a[-1] = grip
        actions.append(a.astype(np.float32))
        acting.append(moving)
        obs, _, _, _, info = env.step(a)
        step += 1
        if moving:
            motion_steps += 1
        if not motion_done and (t + 1 / hz >= stop_time):
            motion_done, motion_end = True, t + 1 / hz
            results.append(False)
        elif moving and (info.get("success") or motion_steps >= limit):
            ok = bool(info.get("success"))
            results.append(ok)
            successes += ok
            motion_end = t + 1 / hz
            if ok and chain:
                nxt = chain.pop(0)
                ln = _line(voice, nxt["instruction"], motion_end + sc.chain_gap, sc.speaker)
                lines.append(ln)
                env.set_task(nxt["task"])
                act_from, motion_steps = ln.end, 0
            else:
                motion_done, chain = True, []
        if step > 200_000:
            raise TaskError(f"task {sc.task}: rollout of seed {sc.seed} did not end")
    T = len(actions)
    duration = T / hz
    fields = dict(sc.fields)
    fields["demo_results"] = results
    if sc.act != "none":
        fields["demo_success"] = bool(results) and all(results) if sc.stop_at is None else None
    if sc.act == "chain":
        fields["chain_completed"] = int(successes)
    ep = RecordedEpisode(
        task=sc.task,
        split=sc.split,
        seed=sc.seed,
        duration=duration,
        audio=place_lines(lines, sc.speaker, voice, duration),
        speech=_speech(lines, sc.speaker),
        answers=_answers(sc.replies, lines, texts),
        mode=sc.mode,
        prompt=sc.prompt,
        env=env.name,
        env_task=str(env.task_name),
        instruction=sc.instruction,
        fps=hz,
        frames={k: np.stack(v) for k, v in frames.items()},
        cameras=cams,
        state=np.stack(states) if states and states[0] is not None else None,
        observations={k: np.stack(v) for k, v in series.items()},
        actions=np.stack(actions),
        acting=np.asarray(acting, dtype=bool),
        fields=fields,
    )
    return ep.validate()


def _line(voice: Any, text: str, at: float, speaker: Any) -> Line:
    n = len(voice.synthesize(text, speaker))
    return Line(text=text, at=round(float(at), 3), seconds=n / SAMPLE_RATE, kind="instruction")


def motion_probe(node: Mapping[str, Any], seed: int, every: int = 5) -> tuple[float, list[str]]:
    """Dry-run the scripted demonstrator on ``node`` from ``reset(seed)`` (state only, no
    cameras): (its motion's length [s], the progress questions whose answer changes during it).
    Tasks time a barge-in or a question inside the motion, and pick stage-dependent questions."""
    env = make_env(node, None if node["_plugin_"] == "tabletop" else 8, cameras=())
    try:
        reset_opts = dict(node.get("_reset", {}))
        obs, _ = env.reset(seed=seed, options=reset_opts or None)
        demo = env.scripted_demonstrator(action_repeat=1)
        limit = int(getattr(env, "max_steps", 10_000))
        seen: dict[str, set[str]] = {}
        probe = hasattr(env, "questions")
        for step in range(1, limit + 1):
            if probe and step % every == 1:
                for q, a in env.questions():
                    seen.setdefault(q, set()).add(a)
            obs, _, _, _, info = env.step(demo(obs))
            if info.get("success"):
                break
        if probe:
            for q, a in env.questions():
                seen.setdefault(q, set()).add(a)
        return step / float(env.control_hz), [q for q, a in seen.items() if len(a) > 1]
    finally:
        env.close()


def motion_seconds(node: Mapping[str, Any], seed: int) -> float:
    """How long the scripted demonstrator takes on ``node`` from ``reset(seed)`` [s]."""
    return motion_probe(node, seed, every=10**9)[0]
