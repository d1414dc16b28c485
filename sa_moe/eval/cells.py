"""How a metric reads in a table cell (``value [lo-hi] n=N``), shared by the report and the
ablation tables, and the suites' column order."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

SUITE_ORDER = ("spatial", "object", "goal", "long", "libero_90", "playtable", "calvin")


def format_value(name: str, m: Mapping[str, Any] | None, na: bool = False) -> str:
    """A metric's cell: ``value [lo-hi] n=N`` (``n/a`` when it does not apply, ``-`` when there
    is nothing to score)."""
    if na:
        return "n/a"
    if m is None or m.get("value") is None:
        return "-"
    ci = m.get("ci95")
    v = _num(name, m["kind"], m["value"])
    inner = (
        f" [{_num(name, m['kind'], ci[0], unit=False)}-{_num(name, m['kind'], ci[1], unit=False)}]"
        if ci
        else ""
    )
    return f"{v}{inner} n={m['n']}"


def _percent(name: str, kind: str) -> bool:
    return kind == "rate" or name.endswith("_wer") or "/wer_" in name


def _num(name: str, kind: str, x: float, unit: bool = True) -> str:
    if _percent(name, kind):
        return f"{100 * x:.1f}" + ("%" if unit else "")
    if name.endswith("_ms_p50") or name.endswith("_ms_p90"):
        return f"{x:.0f}"
    return f"{x:.2f}"


def metric_columns(m: Mapping[str, Any] | None) -> dict[str, Any]:
    """A metric's CSV columns: ``kind``, ``value``, ``ci_lo``, ``ci_hi``, ``n``."""
    m = m or {}
    ci = m.get("ci95") or [None, None]
    return {"kind": m.get("kind"), "value": m.get("value"), "ci_lo": ci[0], "ci_hi": ci[1],
            "n": m.get("n")}  # fmt: skip


def difference_columns(d: Any, diff: str, n: str) -> dict[str, Any]:
    """A difference's CSV columns (``Difference`` or None): ``diff``, its interval, the episodes
    compared (``diff`` and ``n`` name the first and last column)."""
    ci = None if d is None else d.ci95
    return {
        diff: None if d is None else d.diff,
        "diff_lo": None if ci is None else ci[0],
        "diff_hi": None if ci is None else ci[1],
        n: None if d is None else d.n,
    }


__all__ = ["SUITE_ORDER", "difference_columns", "format_value", "metric_columns"]
