"""``sa-moe train``: one training run of a recipe into ``out`` (resumable).

    sa-moe train experiment=ellsa train=tiny out=runs/tiny            data generated into out/data
    sa-moe train experiment=ellsa train=stage2 size=paper train.data=[DIR,...] out=DIR
    sa-moe train ... train.resume=auto                                 (the default) continue in out
    torchrun --nproc_per_node=N -m sa_moe.cli train ... [train.strategy=ddp|fsdp]   N processes
    sa-moe train -m experiment=ellsa,ellsa_sva train.data=[DIR]       a sweep: a directory per job
    sa-moe train experiment=ellsa train=small_stage1 train.expert=speech|action out=DIR
                                    stage 1: that expert alone (speech_alone / action_alone)
    sa-moe train experiment=ellsa speech_output=embedded train=small_stage3 train.init=STAGE2 out=DIR
                                    stage 3: the speech output, the rest frozen (Stage3Trainer)

This is the one place that reads ``cfg.train`` for the command line; ``sa_moe.train`` receives the
config. Settings are checked (``Recipe.from_config``) and the resume rule applied before anything
is built. Under torchrun (``RANK``/``WORLD_SIZE``/``LOCAL_RANK`` set, a world of more than one)
the run is a ``sa_moe.train.distributed.DistributedTrainer`` on a process group; rank 0 chooses
``out``. See ``docs/training.md``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

from omegaconf import DictConfig, OmegaConf, open_dict
from rich.console import Console

from sa_moe.commands import override_key
from sa_moe.errors import SaMoeError
from sa_moe.train.recipe import ALONE, Recipe, TrainConfigError

if TYPE_CHECKING:
    from sa_moe.train.loop import Trainer


def _multirun_dir() -> Path | None:
    """The Hydra job's output directory under ``-m`` (None otherwise)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized() or HydraConfig.get().mode != RunMode.MULTIRUN:
        return None
    return Path(HydraConfig.get().runtime.output_dir)


def out_dir(cfg: DictConfig) -> Path:
    """``out`` (or ``run.out_dir``), else the job's directory under ``-m``, else
    ``runs/train/<experiment>-<time>``; checked writable. Under ``-m`` an ``out`` shared by
    every job is refused."""
    given = cfg.get("out") or (cfg.get("run") or {}).get("out_dir")
    job = _multirun_dir()
    if given and job is not None and not OmegaConf.is_interpolation(cfg, "out"):
        from hydra.core.hydra_config import HydraConfig

        sweep = HydraConfig.get().sweep.dir
        raise TrainConfigError(
            f"out={given} under -m: every job of the sweep would train into it; leave out= away "
            f"(each job then writes its own Hydra job directory under hydra.sweep.dir={sweep}, "
            "e.g. hydra.sweep.dir=runs/sweep), or give a per-job out such as "
            "'out=runs/sweep/${hydra:job.num}'"
        )
    if given:
        out = Path(str(given))
    else:  # under -m: the Hydra job's own directory, never shared between jobs
        out = job or Path(f"runs/train/{cfg.get('name')}-{time.strftime('%Y%m%d-%H%M%S')}")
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


def _given(overrides: list[str], key: str) -> bool:
    return any(override_key(o) == key for o in overrides)


def single_expert_config(cfg: DictConfig) -> DictConfig:
    """``train.expert=speech|action`` (stage 1): the config of that expert's single-expert
    experiment (``speech_alone`` / ``action_alone``), composed from the command line's overrides
    with ``experiment`` replaced, and that expert's tasks unless ``train.tasks`` was given.
    Without ``train.expert`` (or when the experiment already is that one): ``cfg`` itself."""
    expert = cfg.train.get("expert")
    if not expert:
        return cfg
    experiment, tasks = ALONE[str(expert)]
    if cfg.get("name") == experiment:
        return cfg
    if cfg.get("name") in {e for e, _ in ALONE.values()}:
        raise TrainConfigError(
            f"train.expert={expert} with experiment={cfg.get('name')}: that experiment holds the "
            f"other expert; use experiment={experiment}, or leave train.expert away"
        )
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized() or not GlobalHydra.instance().is_initialized():
        raise TrainConfigError(
            f"train.expert={expert} trains the {expert} expert alone, in experiment={experiment}; "
            f"compose the config with experiment={experiment} (sa-moe train does so from its "
            "command line)"
        )
    overrides = [str(o) for o in HydraConfig.get().overrides.task]
    new = [o for o in overrides if not _given([o], "experiment")] + [f"experiment={experiment}"]
    loader = GlobalHydra.instance().config_loader()
    alone = loader.load_configuration(config_name="config", overrides=new, run_mode=RunMode.RUN)
    with open_dict(alone):
        alone.pop("hydra", None)
    if not _given(overrides, "train.tasks"):
        alone.train.tasks = dict(tasks)
    return alone


def trainer_class(recipe: Recipe) -> type[Trainer]:
    """The trainer of ``recipe``'s stage: ``Stage3Trainer`` (the speech output) for stage 3,
    else ``Trainer``."""
    if recipe.stage == 3:
        from sa_moe.train.stage3 import Stage3Trainer

        return Stage3Trainer
    from sa_moe.train.loop import Trainer

    return Trainer


def train_command(cfg: DictConfig, console: Console | None = None) -> dict:
    """Run ``cfg``'s recipe; returns ``{"out", "step", "metrics"}`` (the last logged line)."""
    from sa_moe.train.distributed import DistEnv

    console = console or Console(width=140)
    if not cfg.get("name"):
        raise TrainConfigError("sa-moe train needs an experiment: pass experiment=<name>")
    recipe = Recipe.from_config(cfg.train)  # every train.* key checked before anything else
    env = DistEnv.from_environ()
    if env is not None and recipe.stage == 3:
        raise TrainConfigError(
            "train.stage=3 under torchrun: stage 3 trains the small speech output with the "
            "experts frozen and runs in one process; run it without torchrun"
        )
    if env is None:
        if recipe.strategy != "auto":
            console.print(
                f"notice: train.strategy={recipe.strategy} takes several processes (torchrun "
                "--nproc_per_node=N -m sa_moe.cli train ...); this run is one process",
                highlight=False,
                markup=False,
            )
        out = out_dir(cfg)
        return _train(single_expert_config(cfg), out, console, None)
    from sa_moe.train.distributed import broadcast, device_type, process_group

    with process_group(env, device_type(recipe.device)):
        # rank 0 chooses (and checks) out: a default made of the time could differ per rank
        chosen = broadcast(_attempt(out_dir, cfg) if env.rank == 0 else None)
        if isinstance(chosen, SaMoeError):
            raise chosen
        return _train(single_expert_config(cfg), chosen, console, env)


def _attempt(fn, *args):
    """``fn(*args)``, or the sa-moe error it raised (sent to the other ranks)."""
    try:
        return fn(*args)
    except SaMoeError as exc:
        return exc


def _train(cfg: DictConfig, out: Path, console: Console, env) -> dict:
    if env is None or env.rank == 0:
        console.print(
            f"[bold]train[/] {cfg.name} size={cfg.size.name} stage={cfg.train.get('stage')} "
            f"-> {out}",
            highlight=False,
        )
    if env is None:
        trainer = trainer_class(Recipe.from_config(cfg.train))(cfg, out, console).setup()
    else:
        from sa_moe.train.distributed import DistributedTrainer

        trainer = DistributedTrainer(cfg, out, console, env=env).setup()
        if env.rank:
            console = Console(quiet=True)
    history = trainer.train()
    last = history[-1] if history else {}
    shown = ", ".join(
        f"{k} {v:.4f}" for k, v in last.items() if k in ("loss", "val/loss", "tokens_per_s")
    )
    console.print(f"done: step {trainer.step} ({shown}); {out / 'metrics.jsonl'}", highlight=False)
    return {"out": str(out), "step": trainer.step, "metrics": last}
