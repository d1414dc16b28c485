"""``sa-moe pipeline``: data -> stage 1 -> stage 2 -> stage 3 -> export -> evaluation, resumable.

    sa-moe pipeline experiment=ellsa size=tiny out=runs/pipe/tiny
    sa-moe pipeline experiment=ellsa size=small out=runs/pipe/small       (the CPU budget: docs)
    sa-moe pipeline experiment=ellsa size=paper paths.speech_llm=... out=DIR   (GPUs; documented)
    sa-moe pipeline -m experiment=ellsa,dense,ellsa_sva pipeline.data_dir=runs/pipe/data
                                        the ablations on the same episodes, a job directory each

Each step is the project's own command run as a child process (``python -m sa_moe ...``) with the
overrides this command was given (less ``pipeline.*``, ``out`` and the recipe choice), its output
in ``out/<step>`` and its log in ``out/logs/<step>.log``:

=========  ==================================================================================
data       ``sa-moe data generate`` of ``pipeline.tasks`` (train and validation splits) into
           ``pipeline.data_dir`` (default ``out/data``): shared by a sweep's jobs
stage1     ``sa-moe train train=<size>_stage1 train.expert=speech`` into ``out/stage1_speech``: the
           speech expert alone (speech_alone)
stage2     ``sa-moe train train=<stage 2 recipe> train.init=out/stage1_speech train.tasks=null``: the
           joined SA-MoE on the whole mixture
stage3     ``sa-moe train train=<size>_stage3 speech_output=embedded train.init=out/stage2``
export     ``sa-moe export out/stage3 out=out/export``: the whole ``train.init`` chain merged
eval       ``sa-moe eval checkpoint=out/export split=test eval.asr_judge=out/stage1_speech``:
           the paper's metrics (``out/eval``); stage 1's ASR transcribes the model's voice
=========  ==================================================================================

A step whose output is complete (a dataset of the planned size, a run at its ``max_steps``, an
``export.json``, a ``metrics.json``) is skipped, whoever made it;
an interrupted step is run again and resumes (training from its last checkpoint, generation and
evaluation from the episodes already written). ``out/pipeline.json`` and ``out/pipeline.md`` hold
every step's command, status and wall time; a failing step stops the pipeline with the tail of its
log. Recipes per size (``pipeline.recipes.*=auto``): tiny -> ``tiny_stage1``, ``tiny``,
``tiny_stage3``; small -> ``small_stage1..3``; paper -> ``stage1..3``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from rich.console import Console

from sa_moe.errors import SaMoeError

STEPS = ("data", "stage1", "stage2", "stage3", "export", "eval")
STATE = "pipeline.json"
FORMAT = "sa-moe.pipeline/1"
#: size -> the recipe of each stage when ``pipeline.recipes.<stage>=auto``
RECIPES = {
    "tiny": {"stage1": "tiny_stage1", "stage2": "tiny", "stage3": "tiny_stage3"},
    "small": {"stage1": "small_stage1", "stage2": "small_stage2", "stage3": "small_stage3"},
    "paper": {"stage1": "stage1", "stage2": "stage2", "stage3": "stage3"},
}
#: each training step's directory in ``out`` (CONVENTIONS: stage 1 trains the speech expert alone;
#: ``stage1_action`` is not a default step: see ``docs/training.md``)
DIRS = {"stage1": "stage1_speech", "stage2": "stage2", "stage3": "stage3"}
#: override keys the pipeline sets per step (the user's are not forwarded)
OWN_KEYS = (
    "out",
    "run.out_dir",
    "train",
    "checkpoint",
    "train.init",
    "train.data",
    "train.val_data",
    "train.expert",
    "episodes",
    "split",
    "task",
    "tasks",
)


class PipelineError(SaMoeError, RuntimeError):
    """A pipeline that cannot run or whose step failed (names the step and its log)."""


@dataclass
class Step:
    """One step: its name, the child command line, its output and how to tell it is complete."""

    name: str
    argv: list[str]
    output: Path
    complete: Callable[[], bool]
    info: dict[str, Any] = field(default_factory=dict)


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def forwarded(overrides: Sequence[str]) -> list[str]:
    """The overrides every child gets: all but ``pipeline.*``, ``hydra.*`` and the keys the
    pipeline sets itself (``OWN_KEYS``)."""
    out = []
    for o in overrides:
        k = _key(o)
        if k.startswith(("pipeline.", "hydra.", "hydra/")) or k in OWN_KEYS:
            continue
        out.append(o)
    return out


def _dataset_complete(root: Path, episodes: int) -> bool:
    info = root / "meta" / "info.json"
    if not info.is_file():
        return False
    try:
        return int(json.loads(info.read_text()).get("total_episodes", -1)) == episodes
    except (ValueError, OSError):
        return False


def _training_complete(out: Path) -> bool:
    from sa_moe.train.checkpoint import CHECKPOINTS, LAST, find_checkpoint, read_config

    last = out / CHECKPOINTS / LAST
    if not last.is_file():
        return False
    found = find_checkpoint(out)
    if found is None:
        return False
    step = int(found[0].name) if found[0].name.isdigit() else -1
    return step >= int((read_config(out).get("train") or {}).get("max_steps", 1 << 30))


def _recipe(cfg: DictConfig, stage: str) -> str:
    given = str((cfg.pipeline.get("recipes") or {}).get(stage, "auto"))
    if given != "auto":
        return given
    size = str(cfg.size.name)
    if size not in RECIPES:
        raise PipelineError(
            f"size={size}: no default recipes for the pipeline; give them: "
            f"pipeline.recipes.{stage}=<train/*.yaml name> (and the other stages)"
        )
    return RECIPES[size][stage]


def _steps_of(cfg: DictConfig) -> list[str]:
    steps = [str(s) for s in (OmegaConf.to_container(cfg.pipeline.steps) or [])]
    bad = [s for s in steps if s not in STEPS]
    if bad or not steps:
        from sa_moe.registry.errors import did_you_mean

        hint = f" ({did_you_mean(bad[0], STEPS)})" if bad else ""
        raise PipelineError(
            f"pipeline.steps={steps}: {bad or 'empty'}{hint}; the steps are {', '.join(STEPS)} "
            "(in that order; leave a step out to skip it)"
        )
    return [s for s in STEPS if s in steps]


def _max_steps(cfg: DictConfig, stage: str) -> list[str]:
    n = (cfg.pipeline.get("max_steps") or {}).get(stage)
    return [] if n is None else [f"train.max_steps={int(n)}"]


def plan(cfg: DictConfig, out: Path, overrides: Sequence[str]) -> list[Step]:
    """The pipeline's steps for ``cfg`` (checked before anything runs)."""
    p = cfg.pipeline
    fwd = forwarded(overrides)
    names = _steps_of(cfg)
    data_dir = Path(str(p.data_dir)) if p.get("data_dir") else out / "data"
    train_data, val_data = data_dir / "train", data_dir / "validation"
    tasks = OmegaConf.to_container(p.tasks) if p.get("tasks") else None
    if not isinstance(tasks, dict) or not tasks:
        raise PipelineError(
            f"pipeline.tasks={tasks!r} must map task -> weight, e.g. "
            "'pipeline.tasks={asr: 1, spoken_qa: 1, speech_manipulation: 2}'"
        )
    mix = "{" + ", ".join(f"{k}: {float(v)}" for k, v in tasks.items()) + "}"
    episodes, val_episodes = int(p.episodes), int(p.val_episodes)
    data_keys = ("env", "data.image_size", "data.workers", "data.params", "seed")
    data_env = [o for o in fwd if _key(o) in data_keys]
    has_voice = cfg.get("speech_output") is not None
    steps: list[Step] = []
    for name in names:
        if name == "data":
            for split, root, n in (
                ("train", train_data, episodes),
                ("validation", val_data, val_episodes),
            ):
                if n <= 0:
                    continue
                steps.append(
                    Step(
                        "data" if split == "train" else "data_val",
                        [
                            "data",
                            "generate",
                            f"data.tasks={mix}",
                            f"split={split}",
                            f"episodes={n}",
                            f"out={root}",
                            "data.progress=false",
                            *data_env,
                        ],
                        root,
                        lambda root=root, n=n: _dataset_complete(root, n),
                        {"split": split, "episodes": n},
                    )
                )
        elif name in ("stage1", "stage2", "stage3"):
            run = out / DIRS[name]
            args = [
                "train",
                *fwd,
                f"train={_recipe(cfg, name)}",
                f"out={run}",
                f"train.data=[{train_data}]",
                f"train.val_data=[{val_data}]" if val_episodes > 0 else "train.val_data=[]",
                "train.progress=false",
                *_max_steps(cfg, name),
            ]
            before = {"stage2": "stage1", "stage3": "stage2"}.get(name)
            if before in names or (before and _training_complete(out / DIRS[before])):
                args.append(f"train.init={out / DIRS[before]}")
            if name == "stage1":
                args.append("train.expert=speech")
            elif name == "stage2":
                args.append("train.tasks=null")  # the joined model: the whole mixture
            elif name == "stage3" and not has_voice:
                args.append("speech_output=embedded")
            steps.append(Step(name, args, run, lambda run=run: _training_complete(run)))
        elif name == "export":
            last = next((s for s in ("stage3", "stage2", "stage1") if s in names), None)
            last = last or "stage3"
            exp = out / "export"
            steps.append(
                Step(
                    "export",
                    ["export", str(out / DIRS[last]), f"out={exp}"],
                    exp,
                    lambda exp=exp: (exp / "export.json").is_file(),
                    {"from": last},
                )
            )
        elif name == "eval":
            ev = out / "eval"
            trained = [n for n in ("stage3", "stage2", "stage1") if n in names]
            if "export" in names:
                ckpt = out / "export"
            elif trained:  # the last stage this pipeline trains
                ckpt = out / DIRS[trained[0]]
            else:
                raise PipelineError(
                    f"pipeline.steps={names}: eval needs a model to evaluate; add the stages (or "
                    "export) that make it, or run sa-moe eval checkpoint=DIR yourself"
                )
            args = [
                "eval",
                *fwd,
                f"checkpoint={ckpt}",
                f"out={ev}",
                "eval.progress=false",
                f"episodes={int(p.eval_episodes)}",
            ]
            if "stage1" in names and not any(_key(o) == "eval.asr_judge" for o in fwd):
                # the speech expert trained alone for ASR transcribes the model's voice
                args.append(f"eval.asr_judge={out / DIRS['stage1']}")
            if p.get("eval_tasks"):
                args.append(f"eval.tasks=[{','.join(str(t) for t in p.eval_tasks)}]")
            steps.append(Step("eval", args, ev, lambda ev=ev: (ev / "metrics.json").is_file()))
    return steps


def _read_state(path: Path) -> dict[str, Any]:
    if not path.is_file():
        return {"format": FORMAT, "steps": {}}
    try:
        doc = json.loads(path.read_text())
    except ValueError:
        return {"format": FORMAT, "steps": {}}
    return doc if doc.get("format") == FORMAT else {"format": FORMAT, "steps": {}}


def _write_state(out: Path, state: dict[str, Any]) -> None:
    from sa_moe.train.checkpoint import atomic_write_text

    atomic_write_text(out / STATE, json.dumps(state, indent=2) + "\n")
    lines = [
        f"# pipeline: {state.get('experiment')} size={state.get('size')}",
        "",
        "| step | status | wall time | output | command |",
        "|---|---|---|---|---|",
    ]
    total = 0.0
    for name, s in state["steps"].items():
        secs = float(s.get("seconds") or 0.0)
        total += secs if s.get("status") == "done" and not s.get("skipped") else 0.0
        shown = "skipped (complete)" if s.get("skipped") else s.get("status")
        lines.append(
            f"| {name} | {shown} | {secs / 60:.1f} min | `{s.get('output')}` | "
            f"`sa-moe {' '.join(s.get('argv', []))}` |"
        )
    lines += ["", f"Wall time of the steps run this time: {total / 60:.1f} min.", ""]
    if (out / "eval" / "report.md").is_file():
        lines.append("The evaluation's report: [eval/report.md](eval/report.md).")
    atomic_write_text(out / "pipeline.md", "\n".join(lines) + "\n")


def _tail(path: Path, n: int = 25) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def run_steps(steps: Sequence[Step], out: Path, console: Console, cfg: DictConfig) -> dict:
    """Run ``steps`` in order (skipping the complete ones); returns the pipeline state."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    state = _read_state(out / STATE)
    state.update(experiment=cfg.get("name"), size=str(cfg.size.name))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    progress = Progress(
        TextColumn("[bold]pipeline[/] {task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        disable=not bool(cfg.pipeline.progress),
    )
    with progress:
        task = progress.add_task("", total=len(steps))
        for step in steps:
            rec = state["steps"].get(step.name, {})
            if step.complete():  # its output is there (a shared dataset, a lost pipeline.json)
                base = {"argv": step.argv, "output": str(step.output), "seconds": 0.0}
                rec = {**base, **rec, "status": "done", "skipped": True}
                state["steps"][step.name] = rec
                progress.console.print(
                    f"{step.name}: complete in {step.output}, skipped", highlight=False
                )
                progress.advance(task)
                continue
            progress.update(task, description=step.name)
            log = logs / f"{step.name}.log"
            earlier = float(rec.get("seconds") or 0.0) if rec.get("status") != "done" else 0.0
            rec = {
                "argv": step.argv,
                "output": str(step.output),
                "status": "running",
                "log": str(log),
                **step.info,
            }
            state["steps"][step.name] = rec
            _write_state(out, state)
            t0 = time.time()
            with open(log, "a") as f:
                f.write(f"\n$ sa-moe {' '.join(step.argv)}\n")
                f.flush()
                code = subprocess.call(
                    [sys.executable, "-m", "sa_moe", *step.argv],
                    stdout=f,
                    stderr=subprocess.STDOUT,
                    env=env,
                )
            rec["seconds"] = earlier + time.time() - t0  # an interrupted try's time counts
            if code != 0 or not step.complete():
                rec["status"] = "failed"
                _write_state(out, state)
                raise PipelineError(
                    f"step {step.name} failed (exit {code}); its log is {log}; fix the cause and "
                    f"run the same command again: complete steps are skipped and {step.name} "
                    f"resumes. The log ends:\n{_tail(log)}"
                )
            rec["status"] = "done"
            _write_state(out, state)
            progress.console.print(
                f"{step.name}: done in {rec['seconds'] / 60:.1f} min -> {step.output}",
                highlight=False,
            )
            progress.advance(task)
    _write_state(out, state)
    return state


def pipeline_command(
    cfg: DictConfig, console: Console | None = None, overrides: Sequence[str] | None = None
) -> dict:
    """Run the pipeline of ``cfg`` into ``out`` (see the module docstring); ``overrides``: the
    command line's (default: Hydra's, when it runs the command). Returns the pipeline state."""
    from sa_moe.commands.train import out_dir

    console = console or Console(width=140)
    if not cfg.get("name"):
        raise PipelineError("sa-moe pipeline needs an experiment: pass experiment=<name>")
    if overrides is None:
        from hydra.core.hydra_config import HydraConfig

        overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    out = out_dir(cfg).resolve()
    steps = plan(cfg, out, list(overrides))  # every check before the first child starts
    out.mkdir(parents=True, exist_ok=True)
    console.print(
        f"[bold]pipeline[/] {cfg.name} size={cfg.size.name}: "
        f"{', '.join(s.name for s in steps)} -> {out}",
        highlight=False,
    )
    state = run_steps(steps, out, console, cfg)
    console.print(f"done: {out / 'pipeline.md'}", highlight=False)
    return state


__all__ = ["STEPS", "PipelineError", "Step", "forwarded", "pipeline_command", "plan", "run_steps"]
