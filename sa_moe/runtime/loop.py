"""The environment loop: a duplex session against a simulator, driven by a spoken script.

A spoken instruction (synthesized speech) starts the episode; optional queries or interruptions
are spoken at given seconds; the actions the model emits are executed at the simulator's rate
(10 actions per 1 s block); the loop ends at success, the step limit or the end of the script.
It writes an episode record (JSON), a timeline picture (PNG), the front-camera video (GIF) and,
when the session has a speech output, the model's voice (``speech_out.wav``) and the dialogue
(``episode.wav``: the user left, the model right). A streaming speech output
(``sa_moe.plugins.speech_out``) is started with the episode, speaks its carried backlog in the
blocks where the model says nothing new, and each block's audio is placed at the block's end (when
it is ready).
"""

from __future__ import annotations

import json
import textwrap
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from sa_moe.plugins.envs.base import Env, check_env

from .latency import LatencyReport
from .session import BlockInput, DuplexSession

SAMPLE_RATE = 16000


#: the version of ``sa-moe run``'s / ``sa-moe serve``'s ``episode.json`` (CONVENTIONS "Files"):
#: the runtime's per-block record, not the evaluation record (``sa-moe.episode/1``)
EPISODE_FORMAT = "sa-moe.run-episode/1"


@dataclass
class Utterance:
    """Something the user says at ``at`` seconds (``kind``: instruction, query or interrupt)."""

    at: float
    text: str
    kind: str = "query"


@dataclass
class BlockRecord:
    """What was heard, said and done in one block."""

    block: int
    t: float
    heard: list[str]
    said: str
    silence: bool
    acting: bool
    cancelled: bool
    env_steps: int
    success: bool
    problems: list[str]
    latency_ms: dict[str, float]
    realtime_factor: float
    speech_backlog: int = 0  # speech units carried to later blocks by the speech output
    speech_ms: float = 0.0  # the speech output's synthesis time in this block


@dataclass
class EpisodeRecord:
    """A whole run: the script, per-block records, the outcome and latency statistics."""

    env: str
    task: str
    instruction: str
    script: list[Utterance]
    blocks: list[BlockRecord] = field(default_factory=list)
    success: bool = False
    env_steps: int = 0
    ended_by: str = ""
    latency: dict[str, Any] = field(default_factory=dict)
    malformed_blocks: int = 0
    speech_sample_rate: int = 0
    experiment: str = ""
    checkpoint: str = "none"  # the trained weights (CheckpointRef.label; "none": untrained)
    suite: str | None = None  # the simulator suite, where the env has one
    seed: int = 0
    #: audio tracks ("user" at 16 kHz, "model" at speech_sample_rate), written as WAV, not JSON
    audio: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def to_json(self) -> str:
        """``episode.json`` (``sa-moe.run-episode/1``)."""
        out = asdict(replace(self, audio={}))
        out.pop("audio")
        return json.dumps({"format": EPISODE_FORMAT, **out}, indent=2)


def place_speech(
    script: Sequence[Utterance],
    synthesize: Callable[[str, int], np.ndarray],
    seconds: float,
    seed: int = 0,
) -> tuple[np.ndarray, list[tuple[float, float, str]]]:
    """The user's audio channel [seconds * 16 kHz] with each utterance at its time, and the
    (start, end, text) spans. Later utterances cut earlier ones short (a barge-in does)."""
    n = int(round(seconds * SAMPLE_RATE))
    audio = np.zeros(n, dtype=np.float32)
    spans = []
    for i, u in enumerate(sorted(script, key=lambda u: u.at)):
        wav = np.asarray(synthesize(u.text, seed + i), dtype=np.float32)
        start = int(round(u.at * SAMPLE_RATE))
        if start >= n:
            continue
        seg = wav[: n - start]
        audio[start : start + len(seg)] = seg
        spans.append((u.at, u.at + len(seg) / SAMPLE_RATE, u.text))
    return audio, spans


def run_episode(
    session: DuplexSession,
    env: Env,
    script: Sequence[Utterance],
    *,
    synthesize: Callable[[str, int], np.ndarray],
    seconds: float = 20.0,
    seed: int = 0,
    steps_per_action: int = 1,
    pace: bool = False,
    progress: bool = True,
    on_block: Callable[[int, Any, dict], None] | None = None,
) -> tuple[EpisodeRecord, list[np.ndarray]]:
    """Run one episode; returns the record and the front-camera frames (one per block).

    steps_per_action: simulator steps each model action is held for (tabletop at 20 Hz with 10
    actions per second: 2). pace: sleep so that each block takes at least its duration. The
    observations the session's input segments read are passed on as the env names them; a series
    observation (``session.series_keys``) is every step's readings of the previous block,
    concatenated.
    """
    check_env(env)
    block_s = session.layout.block_seconds
    n_blocks = int(np.ceil(seconds / block_s))
    audio, spans = place_speech(script, synthesize, n_blocks * block_s, seed)
    block_n = int(round(block_s * SAMPLE_RATE))
    obs, _ = env.reset(seed=seed)
    series = session.series_keys
    collected: dict[str, list[np.ndarray]] = {k: [np.asarray(obs[k])] for k in series if k in obs}
    front = env.camera_keys.get("front")
    hold_steps = max(1, round(block_s * float(env.control_hz) / steps_per_action))
    instruction = next((u.text for u in script if u.kind == "instruction"), "")
    rec = EpisodeRecord(
        env=env.name, task=env.task_name, instruction=instruction, script=list(script),
        suite=getattr(env, "suite", None), seed=int(seed),
    )  # fmt: skip
    frames_out: list[np.ndarray] = []
    # a hold keeps the gripper as the reset left it (CALVIN opens with +1, LIBERO with -1)
    gripper = float(getattr(env, "gripper_command", getattr(env, "gripper_open", -1.0)))
    outputs = []
    bar = _progress(progress, n_blocks)
    session.reset(1)
    voice_out = session.speech_output
    if not (
        callable(getattr(voice_out, "step", None)) and callable(getattr(voice_out, "backlog", None))
    ):
        voice_out = None  # a plain hook (or none): no backlog to drain
    if voice_out is not None:
        voice_out.start(1, block_seconds=block_s)
    spoken: list[tuple[float, np.ndarray]] = []
    try:
        for k in range(n_blocks):
            t0 = time.perf_counter()
            chunk = audio[k * block_n : (k + 1) * block_n]
            block_obs = dict(obs)
            for key, parts in collected.items():
                block_obs[key] = np.concatenate(parts, axis=0)
            collected = {key: [] for key in collected}
            out = session.step(BlockInput(chunk, block_obs))
            outputs.append(out)
            item = out.items[0]
            wave = item.audio
            if wave is None and voice_out is not None and voice_out.backlog(0):
                wave = voice_out.step(None)  # a block of silence speaks the carried backlog
            spoke = voice_out is not None and wave is not None
            if wave is not None and len(wave):
                spoken.append(((k + 1) * block_s, np.asarray(wave, dtype=np.float32)))
            steps = 0
            success = terminated = truncated = False
            actions = item.actions
            if actions is None:  # hold: no motion, the gripper as it was (7-D delta convention)
                actions = np.zeros((hold_steps, env.action_dim))
                actions[:, -1] = gripper
            env_error = None
            try:
                for a in actions:
                    gripper = float(a[-1])
                    for _ in range(steps_per_action):
                        obs, _, terminated, truncated, info = env.step(a)
                        for key in collected:
                            collected[key].append(np.asarray(obs[key]))
                        steps += 1
                        success = success or bool(info.get("success"))
                        if terminated or truncated:
                            break
                    if success or terminated or truncated:
                        break
            except Exception as exc:  # noqa: BLE001 - a simulator fault ends this episode, recorded
                env_error = (
                    f"env error at step {rec.env_steps + steps}: {type(exc).__name__}: {exc}"
                )
            rec.env_steps += steps
            if front is not None and front in obs:
                frames_out.append(np.asarray(obs[front]))
            t = k * block_s
            heard = [txt for (s, e, txt) in spans if s < t + block_s and e > t]
            rec.blocks.append(
                BlockRecord(
                    block=k,
                    t=t,
                    heard=heard,
                    said=item.text,
                    silence=item.silence,
                    acting=item.acting,
                    cancelled=item.cancelled,
                    env_steps=steps,
                    success=success,
                    problems=item.problems + ([env_error] if env_error else []),
                    latency_ms={s: v * 1e3 for s, v in out.timings.items()},
                    realtime_factor=out.realtime_factor,
                    speech_backlog=voice_out.backlog(0) if voice_out is not None else 0,
                    speech_ms=voice_out.reports[0].seconds * 1e3 if spoke else 0.0,
                )
            )
            rec.malformed_blocks += bool(item.problems)
            if on_block is not None:
                on_block(k, out, obs)
            if bar is not None:
                bar[0].update(
                    bar[1], advance=1, description=f"block {k} rtf {out.realtime_factor:.2f}"
                )
            if env_error is not None:
                rec.ended_by = "env_error"
                break
            if success:
                rec.success, rec.ended_by = True, "success"
                break
            if terminated or truncated:
                rec.ended_by = "step_limit" if truncated else "terminated"
                break
            if pace:
                time.sleep(max(0.0, block_s - (time.perf_counter() - t0)))
        else:
            rec.ended_by = "end_of_script"
    finally:
        if bar is not None:
            bar[0].stop()
    rec.latency = LatencyReport.from_outputs(outputs).summary()
    if voice_out is not None and voice_out.backlog(0):  # the rest, right after the last block
        spoken.append(((len(rec.blocks) + 1) * block_s, voice_out.flush(0)))
    rec.audio = {"user": audio}
    if session.speech_output is not None:
        from sa_moe.plugins.speech_out import place_chunks

        rate = int(getattr(session.speech_output, "sample_rate", SAMPLE_RATE))
        rec.speech_sample_rate = rate
        rec.audio["model"] = place_chunks(spoken, rate)
    return rec, frames_out


def _progress(enabled: bool, total: int):
    if not enabled:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    prog = Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()
    )
    prog.start()
    return prog, prog.add_task("duplex session", total=total)


def write_outputs(
    rec: EpisodeRecord, frames: list[np.ndarray], out_dir: str | Path
) -> dict[str, Path]:
    """episode.json, timeline.png, front.gif and, with the model's voice, speech_out.wav and
    episode.wav in ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"record": out / "episode.json", "timeline": out / "timeline.png"}
    paths["record"].write_text(rec.to_json())
    plot_timeline(rec, paths["timeline"])
    if frames:
        import imageio.v3 as iio

        paths["video"] = out / "front.gif"
        iio.imwrite(paths["video"], np.stack(frames), duration=200, loop=0)
    if "model" in rec.audio:
        from sa_moe.plugins.speech_out.wav import write_dialogue

        paths.update(
            write_dialogue(out, rec.audio["user"], rec.audio["model"], rec.speech_sample_rate)
        )
    if frames:  # the camera with the dialogue as its sound: one file to watch and hear
        from sa_moe.plugins.speech_out.video import write_episode_mp4
        from sa_moe.plugins.speech_out.wav import DIALOGUE_RATE, dialogue

        user = rec.audio.get("user")
        sound = None
        if user is not None:
            sound = dialogue(user, rec.audio.get("model"), rec.speech_sample_rate)
        block_s = rec.blocks[1].t - rec.blocks[0].t if len(rec.blocks) > 1 else 1.0
        paths["mp4"] = write_episode_mp4(out / "episode.mp4", frames, block_s, sound, DIALOGUE_RATE)
    return paths


def plot_timeline(rec: EpisodeRecord, path: str | Path) -> None:
    """Per block: speech in, text out, action on/off, latency bar (with the real-time line)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(rec.blocks)
    x = np.arange(n)
    fig, axes = plt.subplots(
        4,
        1,
        figsize=(max(8, n * 0.35), 6),
        sharex=True,
        gridspec_kw={"height_ratios": [1, 1, 1, 2]},
    )
    rows = [
        ("speech in", [bool(b.heard) for b in rec.blocks], "tab:blue"),
        ("text out", [not b.silence for b in rec.blocks], "tab:green"),
        ("acting", [b.acting for b in rec.blocks], "tab:orange"),
    ]
    for ax, (name, on, color) in zip(axes, rows, strict=False):
        ax.bar(x, np.asarray(on, float), width=0.9, color=color)
        ax.set_yticks([])
        ax.set_ylabel(name, rotation=0, ha="right", va="center")
    for b in rec.blocks:
        if b.cancelled:
            axes[2].bar(b.block, 1.0, width=0.9, color="tab:red")
    lat = np.array([sum(b.latency_ms.values()) for b in rec.blocks])
    axes[3].bar(
        x,
        lat,
        width=0.9,
        color=["tab:red" if b.realtime_factor > 1 else "tab:gray" for b in rec.blocks],
    )
    block_ms = (rec.blocks[1].t - rec.blocks[0].t) * 1e3 if n > 1 else 1000.0
    axes[3].axhline(block_ms, color="k", linestyle="--", linewidth=1)
    axes[3].set_ylabel("ms / block")
    axes[3].set_xlabel("block")
    title = f"{rec.task}: {rec.instruction!r} - {rec.ended_by}, success={rec.success}"
    fig.suptitle(textwrap.fill(title, 100), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
