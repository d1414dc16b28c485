"""``sa-moe report RUN_DIR... [out=DIR]``: several evaluations side by side.

    sa-moe report runs/eval/ellsa runs/eval/dense out=runs/report/dense
    sa-moe report multirun/2026-12-17/10-00-00          (a Hydra multirun: every job's metrics)
    sa-moe report runs/pipeline                          (finds **/eval/metrics.json)

Writes ``report.md`` (the paper's tables, one row per run, with the paired-bootstrap difference to
the first run and ``n.s.`` where it is not significant), ``report.csv`` and ``report.png``. Where
the runs hold ``ellsa`` and its ablation variants (dense, ellsa_sva/ellsa_sta, ellsa_block048,
ellsa_encoder_swap, speech_alone/action_alone), ``report.md`` also has the paper's ablation tables,
each difference with its interval (``sa_moe.eval.ablations``), with ``ablations.csv`` and
``ablations.png``:

    sa-moe eval -m experiment=ellsa,dense,ellsa_sva,ellsa_sta episodes=50
    sa-moe report multirun/<date>/<time>
"""

from __future__ import annotations

from collections.abc import Sequence

from rich.console import Console

from sa_moe.eval.errors import EvalError


def parse_args(argv: Sequence[str]) -> tuple[list[str], str | None]:
    """(run paths, ``out``) from ``RUN_DIR... out=DIR``; anything else is an error."""
    paths, out = [], None
    for a in argv:
        if a.startswith("out="):
            out = a.split("=", 1)[1] or None
        elif "=" in a or a.startswith("-"):
            raise EvalError(
                f"sa-moe report: unknown argument {a!r}; give RUN_DIR ... and optionally out=DIR"
            )
        else:
            paths.append(a)
    if not paths:
        raise EvalError("sa-moe report: give at least one evaluation: sa-moe report RUN_DIR ...")
    return paths, out


def report_command(argv: Sequence[str], console: Console | None = None) -> dict:
    """Compare the evaluations named in ``argv``; returns the paths written."""
    from sa_moe.eval.report import write_comparison

    console = console or Console(width=140)
    paths, out = parse_args(argv)
    written = write_comparison(paths, out)
    for k, p in written.items():
        console.print(f"{k}: {p}")
    return written
