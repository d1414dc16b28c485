"""``sa-moe run``: a duplex session against a simulator plugin, from a composed config.

This is the one place that reads ``cfg.run``; the session and the loop receive objects.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict
from rich.console import Console
from rich.table import Table

from sa_moe.errors import SaMoeError
from sa_moe.runtime.loop import Utterance, run_episode, write_outputs
from sa_moe.runtime.session import DuplexSession


class RunConfigError(SaMoeError, ValueError):
    """A ``run.*`` setting that cannot work (names the key, the value and the fix)."""


def _number(run: DictConfig, key: str, kind: type = float, *, positive: bool = False) -> float:
    value = run.get(key)
    try:
        out = kind(value)
    except (TypeError, ValueError):
        raise RunConfigError(
            f"run.{key}={value!r} is not a {kind.__name__}; pass e.g. run.{key}=20"
        ) from None
    if positive and not out > 0:
        raise RunConfigError(f"run.{key}={value!r} must be > 0")
    return out


def script_from_config(run: DictConfig, instruction: str) -> list[Utterance]:
    """The spoken script: the env's instruction at ``run.instruction_at``, then ``run.events``;
    an event outside ``[0, run.seconds)`` is refused (it would never be spoken)."""
    seconds = _number(run, "seconds", positive=True)
    at = _number(run, "instruction_at")
    if not 0 <= at < seconds:
        raise RunConfigError(
            f"run.instruction_at={at:g} is outside the {seconds:g} s script; the instruction would "
            "never be spoken: give 0 <= run.instruction_at < run.seconds"
        )
    script = [Utterance(at, instruction, "instruction")]
    for i, ev in enumerate(run.get("events") or []):
        if "at" not in ev or "text" not in ev:
            raise RunConfigError(
                f"run.events[{i}]={OmegaConf.to_container(ev)!r} needs 'at' (seconds) and 'text'"
            )
        try:
            at = float(ev.at)
        except (TypeError, ValueError):
            raise RunConfigError(
                f"run.events[{i}].at={ev.at!r} is not a number of seconds"
            ) from None
        if not 0 <= at < seconds:
            raise RunConfigError(
                f"run.events[{i}] at {at:g} s is outside the {seconds:g} s script and would never "
                f"be spoken; raise run.seconds or move the event"
            )
        script.append(Utterance(at, str(ev.text), str(ev.get("kind", "query"))))
    return script


def _out_dir(cfg: DictConfig) -> Path:
    """The output directory, checked writable before anything expensive runs."""
    from sa_moe.commands import out_dir

    return out_dir(cfg, "run", cfg.name, RunConfigError)


def run_session(system: Any, cfg: DictConfig, context_blocks: int | None) -> DuplexSession:
    """The ``DuplexSession`` of ``cfg.run`` over a built system (``sa-moe run``, ``sa-moe serve``);
    unfed segments hold their fill silently (the caller says so once)."""
    run = cfg.run
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return DuplexSession(
            system,
            backend=run.backend,
            task=run.task,
            temperature=float(run.temperature),
            seed=int(cfg.seed),
            max_action_tokens=int(run.max_action_tokens),
            speech_output=system.speech_output,
            context_blocks=context_blocks,
        )


def run_command(cfg: DictConfig, console: Console | None = None) -> dict:
    """Build the experiment, run one episode, write episode.json / timeline.png / front.gif."""
    from sa_moe.checkpoints import build_with_checkpoint, resolve_checkpoint

    console = console or Console(width=140)
    run = cfg.run
    if cfg.get("env") is None:
        raise RunConfigError("sa-moe run needs an env: add env=tabletop (or env=playtable)")
    if run.backend not in ("incremental", "reprefill"):
        raise RunConfigError(
            f"run.backend={run.backend!r}; choose run.backend=incremental or run.backend=reprefill"
        )
    _number(run, "seconds", positive=True)
    _number(run, "actions_per_second", positive=True)
    _number(run, "max_action_tokens", int, positive=True)
    context_blocks = _context_blocks(run.get("context_blocks"))
    out_dir = _out_dir(cfg)
    with open_dict(cfg):
        if run.get("image_size") is not None and "image_size" in cfg.env:
            cfg.env.image_size = int(_number(run, "image_size", int))
    from sa_moe.runtime.threads import use_streaming_threads

    def say(msg: str) -> None:
        console.print(msg, highlight=False, markup=False, soft_wrap=True)

    ckpt = resolve_checkpoint(cfg, notice=lambda msg: say(f"notice: {msg}"))  # before the build
    threads = use_streaming_threads(run.get("threads", "auto"))
    system = build_with_checkpoint(cfg, ckpt, say=say)
    env = system.env
    script = script_from_config(run, env.instruction)
    session = run_session(system, cfg, context_blocks)
    for name in session.unfed:
        seg = session.layout.segment(name)
        console.print(
            f"notice: segment {name!r} (modality {seg.modality!r}) has no modality in this "
            f"experiment and stays empty; add modalities.{seg.modality}",
            highlight=False,
        )
    voice = system.voice
    steps_per_action = max(1, round(float(env.control_hz) / _number(run, "actions_per_second")))
    console.print(
        f"[bold]{cfg.name}[/] on [bold]{env.task_name}[/]: "
        f"{len(script)} utterance(s), {_number(run, 'seconds'):g} s, backend {run.backend}, "
        f"{threads} thread(s)",
        highlight=False,
    )
    try:
        rec, frames = run_episode(
            session,
            env,
            script,
            synthesize=lambda text, seed: voice.synthesize(text, seed=seed),
            seconds=float(run.seconds),
            seed=int(cfg.seed),
            steps_per_action=steps_per_action,
            pace=bool(run.pace),
            progress=bool(run.progress),
        )
    finally:
        env.close()
    rec.experiment = str(cfg.name or "")
    rec.checkpoint = "none" if ckpt is None else ckpt.label  # as sa-moe eval records it
    paths = write_outputs(rec, frames, out_dir)
    table = Table(title="per block")
    for col in ("block", "heard", "said", "acting", "ms", "rtf"):
        table.add_column(col)
    for b in rec.blocks:
        table.add_row(
            str(b.block),
            " / ".join(b.heard)[:40],
            b.said[:40] or "<silence>",
            "cancelled" if b.cancelled else ("yes" if b.acting else "-"),
            f"{sum(b.latency_ms.values()):.0f}",
            f"{b.realtime_factor:.2f}",
        )
    console.print(table)
    lat = rec.latency
    console.print(
        f"ended by {rec.ended_by}; success={rec.success}; env steps {rec.env_steps}; "
        f"malformed blocks {rec.malformed_blocks}/{len(rec.blocks)}; real-time factor "
        f"p50 {lat['realtime_factor_p50']:.3f} p90 {lat['realtime_factor_p90']:.3f}; "
        f"overruns {lat['overrun_blocks']}",
        highlight=False,
    )
    for k, v in paths.items():
        console.print(f"{k}: {v}")
    return {"record": rec, "paths": paths, "config": OmegaConf.to_container(cfg, resolve=False)}


def _context_blocks(value: object) -> int | None:
    """``run.context_blocks``: a whole number of blocks >= 1, or null (no cap)."""
    if value is None:
        return None
    try:
        n = int(value)  # type: ignore[arg-type]
        ok = float(value) == n and not isinstance(value, bool)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        ok = False
    if not ok or n < 1:
        raise RunConfigError(
            f"run.context_blocks={value!r}: give a whole number of blocks >= 1 (e.g. 120: two "
            "minutes at 1 s blocks), or null to keep the layout's history"
        )
    return n
