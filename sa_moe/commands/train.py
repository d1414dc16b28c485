"""``sa-moe train``: one training run of a recipe into ``out`` (resumable).

    sa-moe train experiment=ellsa train=tiny out=runs/tiny            data generated into out/data
    sa-moe train experiment=ellsa train=stage2 size=paper train.data=[DIR,...] out=DIR
    sa-moe train ... train.resume=auto                                 (the default) continue in out

This is the one place that reads ``cfg.train`` for the command line; ``sa_moe.train`` receives the
config. Settings are checked (``Recipe.from_config``) and the resume rule applied before anything
is built. See ``docs/training.md``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from omegaconf import DictConfig
from rich.console import Console

from sa_moe.train.recipe import Recipe, TrainConfigError


def _multirun_dir() -> Path | None:
    """The Hydra job's output directory under ``-m`` (None otherwise)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized() or HydraConfig.get().mode != RunMode.MULTIRUN:
        return None
    return Path(HydraConfig.get().runtime.output_dir)


def out_dir(cfg: DictConfig) -> Path:
    """``out`` (or ``run.out_dir``), else the job's directory under ``-m``, else
    ``runs/train/<experiment>-<time>``; checked writable."""
    given = cfg.get("out") or (cfg.get("run") or {}).get("out_dir")
    if given:
        out = Path(str(given))
    else:  # under -m: the Hydra job's own directory, never shared between jobs
        out = _multirun_dir() or Path(
            f"runs/train/{cfg.get('name')}-{time.strftime('%Y%m%d-%H%M%S')}"
        )
    probe = out
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise TrainConfigError(f"out={str(out)!r}: {str(probe)!r} is a file; choose another out=")
    if not os.access(probe, os.W_OK):
        raise TrainConfigError(
            f"out={str(out)!r}: {str(probe)!r} is not writable; choose another out="
        )
    return out


def train_command(cfg: DictConfig, console: Console | None = None) -> dict:
    """Run ``cfg``'s recipe; returns ``{"out", "step", "metrics"}`` (the last logged line)."""
    from sa_moe.train.loop import Trainer

    console = console or Console(width=140)
    if not cfg.get("name"):
        raise TrainConfigError("sa-moe train needs an experiment: pass experiment=<name>")
    Recipe.from_config(cfg.train)  # every train.* key checked before anything else
    out = out_dir(cfg)
    console.print(
        f"[bold]train[/] {cfg.name} size={cfg.size.name} stage={cfg.train.get('stage')} -> {out}",
        highlight=False,
    )
    trainer = Trainer(cfg, out, console).setup()
    history = trainer.train()
    last = history[-1] if history else {}
    shown = ", ".join(
        f"{k} {v:.4f}" for k, v in last.items() if k in ("loss", "val/loss", "tokens_per_s")
    )
    console.print(f"done: step {trainer.step} ({shown}); {out / 'metrics.jsonl'}", highlight=False)
    return {"out": str(out), "step": trainer.step, "metrics": last}
