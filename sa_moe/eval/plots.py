"""The report's pictures: rates with their intervals, the per-block latency histogram, and one
timeline per task (what was heard and said, in words, and when the arm acted)."""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .records import EvalEpisode

#: rates that are not success numbers of a table (left out of the rates plot)
_SKIP = ("cost/", "eval/", "duplex/false_refusal")


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rates(metrics: Mapping[str, Mapping[str, Any]]) -> list[tuple[str, Mapping[str, Any]]]:
    return [
        (n, m)
        for n, m in metrics.items()
        if m.get("kind") == "rate" and m.get("value") is not None and not n.startswith(_SKIP)
    ]


def rates_plot(metrics: Mapping[str, Mapping[str, Any]], path: Path) -> bool:
    """Every rate with its Wilson interval, as horizontal bars; False when there is none."""
    rows = _rates(metrics)
    if not rows:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 0.3 * len(rows) + 1.2))
    y = range(len(rows))
    vals = [100 * m["value"] for _, m in rows]
    lo = [100 * (m["value"] - m["ci95"][0]) if m.get("ci95") else 0 for _, m in rows]
    hi = [100 * (m["ci95"][1] - m["value"]) if m.get("ci95") else 0 for _, m in rows]
    ax.barh(list(y), vals, xerr=[lo, hi], color="tab:blue", alpha=0.8, capsize=3)
    ax.set_yticks(list(y), [f"{n} (n={m['n']})" for n, m in rows], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(0, 100)
    ax.set_xlabel("% (95% Wilson interval)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def latency_histogram(episodes: Sequence[EvalEpisode], path: Path) -> bool:
    """Per-block compute [ms] of every block that ran a model, with the block length."""
    ms = [
        sum(b.latency_ms.values())
        for e in episodes
        for b in e.blocks
        if b.realtime_factor is not None
    ]
    if not ms:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.hist(ms, bins=min(40, max(5, len(ms) // 3)), color="tab:gray")
    block_ms = 1e3 * episodes[0].block_seconds
    ax.axvline(block_ms, color="k", linestyle="--", linewidth=1, label=f"block {block_ms:.0f} ms")
    ax.set_xlabel("compute per block [ms]")
    ax.set_ylabel("blocks")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def timeline_plot(ep: EvalEpisode, path: Path) -> None:
    """One episode over seconds: the user's lines and the model's words as text, acting spans."""
    plt = _plt()
    end = max([b.t + ep.block_seconds for b in ep.blocks] + [s.end for s in ep.speech] + [1.0])
    fig, ax = plt.subplots(figsize=(max(8, min(24, end * 0.6)), 3.2))
    for s in ep.speech:
        ax.barh(2, s.end - s.start, left=s.start, height=0.6, color="tab:blue", alpha=0.5)
        ax.text(s.start, 2.4, textwrap.shorten(s.text, 60), fontsize=7, va="bottom")
    said = [b for b in ep.blocks if b.said.strip()]
    for b in said:
        ax.barh(1, ep.block_seconds, left=b.t, height=0.6, color="tab:green", alpha=0.5)
    for i, b in enumerate(said[:40]):
        ax.text(b.t, 1.35 + 0.25 * (i % 2), textwrap.shorten(b.said, 24), fontsize=6)
    start = None
    for b in [*ep.blocks, None]:
        on = b is not None and b.acting
        if on and start is None:
            start = b.t
        if not on and start is not None:
            stop = b.t if b is not None else ep.blocks[-1].t + ep.block_seconds
            ax.barh(0, stop - start, left=start, height=0.6, color="tab:orange")
            start = None
    for b in ep.blocks:
        if b.cancelled:
            ax.barh(0, ep.block_seconds, left=b.t, height=0.6, color="tab:red", alpha=0.6)
    ax.set_yticks([0, 1, 2], ["acting", "said", "heard"])
    ax.set_ylim(-0.5, 3.2)
    ax.set_xlim(0, end)
    ax.set_xlabel("seconds")
    outcome = "crashed" if ep.error else f"success={ep.success}" if ep.success is not None else ""
    ax.set_title(f"{ep.name} (seed {ep.seed}) {outcome}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def write_plots(
    out: Path, episodes: Sequence[EvalEpisode], metrics: Mapping[str, Mapping[str, Any]]
) -> list[Path]:
    """``out/plots/``: rates.png, latency.png and timeline-<task>.png (each task's first
    episode); returns the paths written."""
    folder = Path(out) / "plots"
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    if rates_plot(metrics, folder / "rates.png"):
        paths.append(folder / "rates.png")
    if latency_histogram(episodes, folder / "latency.png"):
        paths.append(folder / "latency.png")
    seen = set()
    for ep in episodes:
        if ep.task in seen or not ep.blocks:
            continue
        seen.add(ep.task)
        p = folder / f"timeline-{ep.task}.png"
        timeline_plot(ep, p)
        paths.append(p)
    return paths


def comparison_plot(views: Sequence[Any], path: Path) -> bool:
    """The rates every compared run has, as grouped bars with their intervals."""
    names = [n for n, _ in _rates(views[0].metrics)] if views else []
    names = [n for n in names if all(v.metrics.get(n, {}).get("value") is not None for v in views)]
    if not names:
        return False
    plt = _plt()
    import numpy as np

    k = len(views)
    fig, ax = plt.subplots(figsize=(7, 0.3 * len(names) * k + 1.5))
    y = np.arange(len(names)) * (k + 1)
    for i, v in enumerate(views):
        ms = [v.metrics[n] for n in names]
        vals = [100 * m["value"] for m in ms]
        err = [
            [100 * (m["value"] - m["ci95"][0]) if m.get("ci95") else 0 for m in ms],
            [100 * (m["ci95"][1] - m["value"]) if m.get("ci95") else 0 for m in ms],
        ]
        ax.barh(y + i, vals, xerr=err, capsize=2, label=v.label)
    ax.set_yticks(y + (k - 1) / 2, names, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(0, 100)
    ax.set_xlabel("% (95% interval)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def ablation_plot(rows: Sequence[Mapping[str, Any]], path: Path) -> bool:
    """The ablation tables' differences of rates (``ablations.csv`` rows of variants), one
    horizontal interval per (ablation, model, metric) around a line at 0; hollow where not
    significant. False when there is none."""
    pts = [
        r
        for r in rows
        if not r["reference"] and r["kind"] == "rate" and r["diff"] is not None
        and r["diff_lo"] is not None
    ]  # fmt: skip
    if not pts:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 0.28 * len(pts) + 1.3))
    for i, r in enumerate(pts):
        d, lo, hi = (100 * r[k] for k in ("diff", "diff_lo", "diff_hi"))
        color = "tab:blue" if r["significant"] else "tab:gray"
        ax.errorbar([d], [i], xerr=[[d - lo], [hi - d]], fmt="o", color=color, capsize=2,
                    markerfacecolor=color if r["significant"] else "white")  # fmt: skip
    labels = [f"{r['ablation']}: {r['model']}: {r['metric']}" + ("" if r["test"] == "paired" else f" ({r['test']})")
              for r in pts]  # fmt: skip
    ax.set_yticks(range(len(pts)), labels, fontsize=6)
    ax.invert_yaxis()
    ax.axvline(0, color="k", linewidth=0.8)
    ax.set_xlabel("difference to the reference [pp] (95% interval; hollow: n.s.)")
    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return True
