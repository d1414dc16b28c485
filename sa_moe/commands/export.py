"""``sa-moe export CKPT out=DIR``: a trained checkpoint as Hugging Face experts plus its parts.

    sa-moe export runs/tiny out=exports/tiny                  a training out (its last checkpoint)
    sa-moe export runs/tiny/checkpoints/50 out=exports/s50    one step directory
    sa-moe run experiment=ellsa checkpoint=exports/tiny       the export loaded back

``CKPT`` arrives as ``checkpoint=`` (the CLI turns the positional path into it). The export is
written by ``sa_moe.train.export`` (layout in its docstring and ``docs/training.md``).
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, ListConfig
from rich.console import Console
from rich.table import Table

from sa_moe.checkpoints import check_matches, open_checkpoint
from sa_moe.train.export import ExportError, export_checkpoint


def export_command(cfg: DictConfig, console: Console | None = None) -> dict:
    """Export ``cfg.checkpoint`` into ``out`` (default ``runs/export/<experiment>-<time>``);
    returns ``{"out", "seconds", "bytes", "experts", "parts"}``."""
    console = console or Console(width=140)
    given = cfg.get("checkpoint")
    if isinstance(given, ListConfig):
        raise ExportError(f"one CKPT at a time, got {list(given)}; run one export per checkpoint")
    if given in (None, "auto", "none"):
        raise ExportError(
            f"checkpoint={given!r}: give the checkpoint to export: "
            "sa-moe export CKPT out=DIR (a training out, a checkpoints/<step> directory or an "
            "export)"
        )
    train = cfg.get("train") or {}
    ref = open_checkpoint(str(given), trust_dcp=bool(train.get("trust_dcp", False)))
    check_matches(ref, cfg)  # an experiment=/size= given must be the checkpoint's
    from sa_moe.commands import out_dir

    out = out_dir(cfg, "export", ref.experiment, ExportError)
    console.print(f"[bold]export[/] {ref.label} -> {out}", highlight=False)
    result = export_checkpoint(ref, out)
    table = Table(title=f"export of {ref.experiment} (size {ref.size})")
    for col in ("part", "path", "MB"):
        table.add_column(col, justify="right" if col == "MB" else "left")

    def mb(p: Path) -> str:
        files = [p] if p.is_file() else [f for f in p.rglob("*") if f.is_file()]
        return f"{sum(f.stat().st_size for f in files) / 1e6:.2f}"

    for name, d in result.experts.items():
        table.add_row(f"expert {name}", str(d), mb(d))
    for prefix, f in result.parts.items():
        table.add_row(prefix, str(f), mb(f))
    console.print(table)
    console.print(
        f"done in {result.seconds:.1f} s, {result.bytes / 1e6:.2f} MB; load it back with "
        f"checkpoint={out} (paths for size=paper: {out / 'paths.yaml'})",
        highlight=False,
    )
    return {
        "out": str(out),
        "seconds": result.seconds,
        "bytes": result.bytes,
        "experts": {n: str(d) for n, d in result.experts.items()},
        "parts": {p: str(f) for p, f in result.parts.items()},
    }
