"""The shipped trained default: ``sa_moe/assets/checkpoints/ellsa-tiny/``, made by the pipeline.

``python -m sa_moe.assets.regenerate --what checkpoint [--work DIR]`` runs
``sa-moe pipeline`` with ``SHIPPED_RUN`` (data -> stage 1 -> 2 -> 3 -> export -> eval on the test
split, seeded; resumable in ``--work``, default ``runs/regenerate/ellsa-tiny``), then copies the
export into the package with the evaluation's ``metrics.json`` and a ``README.md`` of its numbers.
``checkpoint=auto`` (the default of ``sa-moe run`` and ``sa-moe eval``) loads it for
``experiment=ellsa size=tiny``. An export is safetensors + JSON/YAML only, read as data.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

#: the pipeline of the shipped checkpoint: experiment, size, data, and the stages' budgets
SHIPPED_RUN: tuple[str, ...] = (
    "experiment=ellsa",
    "size=tiny",
    # the acting tasks on one scene task, the main job's (goal/open_drawer): at this size and
    # budget the model learns one task closed loop (70% from 800 steps) but not ten at once
    "data.params={speech_manipulation: {suites: [goal], tasks: [0]}, "
    "speaking_while_acting: {suites: [goal], tasks: [0]}, barge_in: {suites: [goal], tasks: [0]}}",
    "pipeline.tasks={speech_manipulation: 4, speaking_while_acting: 1, barge_in: 1, asr: 1, "
    "spoken_qa: 1, context_vqa: 1, defective_instruction: 1}",
    "pipeline.episodes=800",
    "pipeline.val_episodes=24",
    "pipeline.eval_episodes=10",
    "pipeline.max_steps={stage1: 200, stage2: 1500, stage3: 300}",
    "train.batch_size=4",
    "train.micro_batch_size=4",
    "train.val_every=250",
    "train.save_every=250",
)
NAME = "ellsa-tiny"


def _table(metrics: dict[str, Any]) -> str:
    rows = ["| metric | value | n | 95% interval |", "|---|---|---|---|"]
    for name, m in sorted(metrics.items()):
        if not isinstance(m, dict) or m.get("value") is None:
            continue
        lo, hi = (m.get("ci95") or [None, None])[:2]
        ci = f"[{lo:.3g}, {hi:.3g}]" if lo is not None and hi is not None else ""
        rows.append(f"| {name} | {m['value']:.4g} | {m.get('n', '')} | {ci} |")
    return "\n".join(rows)


def _val_line(work: Path) -> str:
    """The first, best and last validation loss of each stage, in words."""
    path = work / "learning_curves.json"
    if not path.is_file():
        return "no validation losses"
    runs = json.loads(path.read_text()).get("runs", {})
    parts = []
    for name, r in runs.items():
        v = r.get("val_loss")
        if v:
            parts.append(
                f"{name} validation loss {v['first'][1]:.3f} at step {v['first'][0]}, best "
                f"{v['best'][1]:.3f} at {v['best'][0]}, last {v['last'][1]:.3f} at {v['last'][0]}"
            )
    return "; ".join(parts) or "no validation losses"


def build_shipped(root: Path, work: Path) -> Path:
    """Run the pipeline of ``SHIPPED_RUN`` in ``work`` and install its export as
    ``root/checkpoints/ellsa-tiny``; returns that folder."""
    from sa_moe.checkpoints import SHIPPED
    from sa_moe.commands.pipeline import pipeline_command
    from sa_moe.conf import compose

    work = Path(work).resolve()
    cfg = compose([*SHIPPED_RUN, f"out={work}"])
    state = pipeline_command(cfg, overrides=list(SHIPPED_RUN))
    dest = Path(root) / SHIPPED / NAME
    tmp = dest.with_name(f".{NAME}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(work / "export", tmp)
    metrics = json.loads((work / "eval" / "metrics.json").read_text())
    (tmp / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    steps = state["steps"]
    timing = "\n".join(
        f"| {name} | {float(s.get('seconds') or 0) / 60:.1f} min |" for name, s in steps.items()
    )
    size = sum(f.stat().st_size for f in tmp.rglob("*") if f.is_file())
    curves = [n for n in ("learning_curves.json", "learning_curves.png") if (work / n).is_file()]
    for name in curves:  # the stages' losses (not counted in the export's size)
        shutil.copy2(work / name, tmp / name)
    curves_line = (
        "The stages' training and validation losses: [learning_curves.png](learning_curves.png)\n"
        f"(`learning_curves.json`: {_val_line(work)})."
        if curves
        else "(No learning curves: the pipeline did not write them.)"
    )
    (tmp / "README.md").write_text(
        f"""# {NAME}: the shipped trained default

`sa-moe run experiment=ellsa env=tabletop` loads it (`checkpoint=auto`; `checkpoint=none` gives the
untrained model). An export (`sa_moe/train/export.py`): each expert a Hugging Face
`save_pretrained` directory, the speech encoder, adapter and speech output in `parts/`,
{size / 1e6:.1f} MB, safetensors + JSON/YAML only.

Made, deterministically on a CPU, by

    python -m sa_moe.assets.regenerate --what checkpoint

which runs `sa-moe pipeline` with `sa_moe.assets.trained.SHIPPED_RUN`:

    sa-moe pipeline {" ".join(repr(o) if " " in o else o for o in SHIPPED_RUN)}

| step | wall time (2 CPU cores) |
|---|---|
{timing}

{curves_line}

## Measured on the {metrics.get("split", "test")} split by `sa-moe eval` (other seeds, speakers and questions than training)

{_table(metrics.get("metrics", {}))}
"""
    )
    if dest.exists():
        shutil.rmtree(dest)
    tmp.rename(dest)
    return dest


__all__ = ["NAME", "SHIPPED_RUN", "build_shipped"]
