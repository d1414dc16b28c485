"""Learning curves of training runs, from their ``metrics.jsonl`` (``sa_moe/train/loop.py``).

``read_curves(run)`` gives every logged loss series of one run: ``loss`` and ``loss/<expert>``,
``loss/<task>`` (training, per step) and the same under ``val/`` (per validation). ``summarise``
keeps what a reader needs (the training loss averaged over windows, every validation point), and
``curves_plot`` draws one panel per run. ``sa-moe pipeline`` writes both for its stages
(``out/learning_curves.{json,png}``), and the shipped checkpoint carries them.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .loop import METRICS

Series = list[tuple[int, float]]
FORMAT = "sa-moe.learning-curves/1"


def read_curves(run: Path) -> dict[str, Series]:
    """Every loss series of ``run/metrics.jsonl``: name -> [(step, value)] in step order (an
    empty dict when the run has no metrics yet). A line that does not parse is refused with its
    number: a curve with a hole would mislead."""
    path = Path(run) / METRICS
    if not path.is_file():
        return {}
    out: dict[str, Series] = {}
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            step = int(rec["step"])
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            raise ValueError(f"{path}:{i} is not a JSON metrics line ({exc!r})") from None
        for k, v in rec.items():
            is_loss = k == "loss" or k.startswith(("loss/", "val/loss"))
            if is_loss and isinstance(v, (int, float)) and math.isfinite(v):
                out.setdefault(k, []).append((step, float(v)))
    for series in out.values():
        series.sort()
    return out


def _windows(series: Series, window: int) -> Series:
    """The mean of each ``window`` consecutive steps, at the window's last step."""
    out: Series = []
    for _, group in itertools.groupby(series, key=lambda p: (p[0] - 1) // window):
        g = list(group)
        out.append((g[-1][0], sum(v for _, v in g) / len(g)))
    return out


def summarise(curves: Mapping[str, Series], window: int = 50) -> dict[str, Any]:
    """The training series averaged over ``window`` steps, the validation series whole, and the
    first/last/best validation loss: a few KB however long the run."""
    series = {
        k: (v if k.startswith("val/") else _windows(v, window)) for k, v in sorted(curves.items())
    }
    val = curves.get("val/loss") or []
    doc: dict[str, Any] = {
        "window": window,
        "series": {k: [list(p) for p in v] for k, v in series.items()},
    }
    if val:
        best = min(val, key=lambda p: p[1])
        doc["val_loss"] = {"first": list(val[0]), "last": list(val[-1]), "best": list(best)}
    steps = [s for v in curves.values() for s, _ in v]
    doc["steps"] = max(steps) if steps else 0
    return doc


def write_curves(runs: Mapping[str, Path], out: Path, window: int = 50) -> list[Path]:
    """``out/learning_curves.json`` (per run: ``summarise``) and ``out/learning_curves.png``
    for the ``runs`` (name -> run directory) that have metrics; returns the files written."""
    curves = {name: read_curves(run) for name, run in runs.items()}
    curves = {name: c for name, c in curves.items() if c}
    if not curves:
        return []
    from .checkpoint import atomic_write_text

    doc = {"format": FORMAT, "runs": {name: summarise(c, window) for name, c in curves.items()}}
    js = Path(out) / "learning_curves.json"
    atomic_write_text(js, json.dumps(doc, indent=1) + "\n")
    png = Path(out) / "learning_curves.png"
    curves_plot(curves, png, window)
    return [js, png]


def curves_plot(curves: Mapping[str, Mapping[str, Series]], path: Path, window: int = 50) -> None:
    """One panel per run: the training loss (``window``-step means) and the validation loss,
    with the per-expert validation losses lighter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(curves)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.2), squeeze=False)
    for ax, (name, c) in zip(axes[0], curves.items(), strict=True):
        if c.get("loss"):
            s, v = zip(*_windows(c["loss"], window), strict=True)
            ax.plot(s, v, color="tab:blue", label=f"train (mean of {window})")
        if c.get("val/loss"):
            s, v = zip(*c["val/loss"], strict=True)
            ax.plot(s, v, "o-", color="tab:red", ms=3, label="validation")
        for k in ("val/loss/speech", "val/loss/action"):
            if c.get(k):
                s, v = zip(*c[k], strict=True)
                ax.plot(s, v, "--", lw=1, alpha=0.6, label=k.removeprefix("val/loss/"))
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("step")
        ax.set_ylabel("loss")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


__all__ = ["FORMAT", "curves_plot", "read_curves", "summarise", "write_curves"]
