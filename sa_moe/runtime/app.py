"""``sa-moe run``: a duplex session against a simulator plugin, from a composed config."""

from __future__ import annotations

import time
from pathlib import Path

from omegaconf import DictConfig, OmegaConf, open_dict
from rich.console import Console
from rich.table import Table

from .loop import Utterance, run_episode, write_outputs
from .parts import parts_from_system
from .session import DuplexSession


def script_from_config(run: DictConfig, instruction: str) -> list[Utterance]:
    """The spoken script: the env's instruction at ``run.instruction_at``, then ``run.events``."""
    script = [Utterance(float(run.instruction_at), instruction, "instruction")]
    for ev in run.get("events") or []:
        script.append(Utterance(float(ev.at), str(ev.text), str(ev.get("kind", "query"))))
    return script


def run_command(cfg: DictConfig, console: Console | None = None) -> dict:
    """Build the experiment, run one episode, write episode.json / timeline.png / front.gif."""
    from sa_moe.build import build
    from sa_moe.plugins.speech.tts import EspeakSynthesizer

    console = console or Console(width=140)
    run = cfg.run
    if cfg.get("env") is None:
        raise ValueError("sa-moe run needs an env: add env=tabletop (or env=playtable)")
    with open_dict(cfg):
        if run.get("image_size") is not None:
            cfg.env.image_size = int(run.image_size)
    system = build(cfg)
    parts = parts_from_system(system)
    session = DuplexSession(
        parts,
        backend=run.backend,
        task=run.task,
        temperature=float(run.temperature),
        seed=int(cfg.seed),
        max_action_tokens=int(run.max_action_tokens),
    )
    env = system.env
    synth = EspeakSynthesizer()
    script = script_from_config(run, env.instruction)
    steps_per_action = max(1, round(float(getattr(env, "control_hz", 10)) / run.actions_per_second))
    console.print(
        f"[bold]{cfg.name}[/] on [bold]{getattr(env, 'task_name', cfg.env._plugin_)}[/]: "
        f"{len(script)} utterance(s), {run.seconds:g} s, backend {run.backend}",
        highlight=False,
    )
    try:
        rec, frames = run_episode(
            session,
            env,
            script,
            synthesize=lambda text, seed: synth.synthesize(text, seed=seed),
            seconds=float(run.seconds),
            seed=int(cfg.seed),
            steps_per_action=steps_per_action,
            pace=bool(run.pace),
            progress=bool(run.progress),
        )
    finally:
        env.close()
    out_dir = Path(run.out_dir or f"runs/{cfg.name}-{time.strftime('%Y%m%d-%H%M%S')}")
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
