"""The paper's ablation tables from compared evaluations (``sa-moe report``).

When the runs given to ``sa-moe report`` hold the reference model (experiment ``ellsa``) and one
of its ablation variants, one table per ablation is written, shaped like the paper's appendix
(one row per model, the paper's columns as sub-tables (a), (b), ...):

- SA-MoE vs one dense model: ``ellsa`` vs ``dense`` (Table "Comparison between SA-MoE and using
  one dense model");
- the number of experts: ``ellsa`` vs ``ellsa_sva`` / ``ellsa_sta``;
- the time block: ``ellsa`` (1 s) vs ``ellsa_block048`` (0.48 s), with the per-block latency;
- the speech encoder: ``ellsa`` vs ``ellsa_encoder_swap``, speaking (acting) alone and while
  acting (speaking), with the within-run gap as the paper gives it;
- joined vs individual experts: ``ellsa`` vs ``speech_alone`` and ``action_alone``, each on the
  metrics it has.

Only model runs take part (a baseline policy is not an ablation). Every variant cell carries the
difference to the reference run with its 95% interval, marked ``n.s.`` where the interval
contains 0 (CONVENTIONS "Metrics"). The test is the paired bootstrap over the episode keys (task,
seed) both runs hold (at least 2); where the runs share none (other seeds or splits) it falls back
to an unpaired bootstrap of each run's episodes (``†``); where a run kept no episode records, to
the MOVER interval (Zou & Donner 2008; Newcombe's for two rates) from the two runs' own intervals
(``‡``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .stats import N_BOOT, Difference, _nan, _ratio_boot, paired_bootstrap, quantile, ratio

Column = tuple[str, str]  # (header, metric); a metric ending in "/*": one column per suite

SPEECH = (
    "Speech interaction (S2T)",
    (("ASR WER", "speech/asr_wer"), ("QA S2T", "speech/qa_accuracy")),
)
ACTING = (
    "Robot manipulation: success rate",
    (("", "acting/success/*"), ("Average", "acting/success")),
)
LATENCY = (
    "Per-block latency",
    (
        ("total p50 [ms]", "cost/latency_total_ms_p50"),
        ("total p90 [ms]", "cost/latency_total_ms_p90"),
        ("RTF p50", "cost/rtf_p50"),
        ("response delay [s]", "duplex/response_delay_s"),
    ),
)
SPEAKING_SWA = (
    "Speech interaction (S2T): speaking alone and while acting",
    (("QA alone", "speech/qa_accuracy"), ("QA while acting", "swa/qa_accuracy")),
)
ACTING_SWA = (
    "Robot manipulation: acting alone and while speaking",
    (
        ("alone", "acting/success/*"),
        ("alone: average", "acting/success"),
        ("while speaking", "swa/success/*"),
        ("while speaking: average", "swa/success"),
    ),
)
#: within-run gaps the speech-encoder table adds: (header, alone metric, while-acting metric)
SWA_GAPS = (
    ("QA gap (rel.)", "speech/qa_accuracy", "swa/qa_accuracy"),
    ("success gap (rel.)", "acting/success", "swa/success"),
)


@dataclass(frozen=True)
class Ablation:
    """One of the paper's ablation tables: the ``base`` experiment's row against ``variants``
    (experiment -> row label), in sub-tables ``parts`` ((title, columns))."""

    key: str
    title: str
    base_label: str
    variants: Mapping[str, str]
    parts: tuple[tuple[str, tuple[Column, ...]], ...]
    gaps: tuple[tuple[str, str, str], ...] = ()
    base: str = "ellsa"


ABLATIONS: tuple[Ablation, ...] = (
    Ablation(
        "dense",
        "SA-MoE vs one dense model (paper: Comparison between SA-MoE and using one dense model)",
        "SA-MoE (ellsa)",
        {"dense": "Dense (dense)"},
        (SPEECH, ACTING),
    ),
    Ablation(
        "experts",
        "Number of experts (paper: Ablation study on the number of experts)",
        "2 (Speech, Action)",
        {"ellsa_sva": "3 (Speech, Vision, Action)", "ellsa_sta": "3 (Speech, Text, Action)"},
        (SPEECH, ACTING),
    ),
    Ablation(
        "block",
        "Time block duration (paper: Ablation study on time block duration)",
        "1 s (ellsa)",
        {"ellsa_block048": "0.48 s (ellsa_block048)"},
        (SPEECH, ACTING, LATENCY),
    ),
    Ablation(
        "encoder",
        "Speech encoder (paper: Ablation study on speech encoder)",
        "streaming Mamba (ellsa)",
        {"ellsa_encoder_swap": "causal Transformer (ellsa_encoder_swap)"},
        (SPEAKING_SWA, ACTING_SWA),
        gaps=SWA_GAPS,
    ),
    Ablation(
        "experts_alone",
        "Joined vs individual experts (paper: Comparison between ELLSA and individual experts)",
        "SA-MoE (ellsa)",
        {
            "speech_alone": "Speech expert (speech_alone)",
            "action_alone": "Action expert (action_alone)",
        },
        (SPEECH, ACTING),
    ),
)

PAIRED, UNPAIRED, MOVER = "paired", "unpaired", "mover"
MARK = {PAIRED: "", UNPAIRED: "†", MOVER: "‡"}
FOOTNOTE = (
    "Δ: the difference to the reference row with its 95% interval; `n.s.` where the interval "
    "contains 0. Paired bootstrap over the episodes (task, seed) both runs played; "
    "† unpaired bootstrap (the runs share no episodes: other seeds or splits); "
    "‡ MOVER interval from the two runs' own intervals (a run kept no episode records)."
)


# ---------------------------------------------------------------------------------- statistics
def unpaired_bootstrap(
    a: Mapping[Any, Any],
    b: Mapping[Any, Any],
    statistic: Callable[[Sequence[Any]], float | None] = ratio,
    *,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> Difference:
    """``statistic(b) - statistic(a)`` when the runs share no episodes: each run's episodes are
    resampled on their own (seeded), the interval is the percentiles of the differences;
    ``n`` is the smaller run's episode count."""
    sa, sb = list(a.values()), list(b.values())
    if not sa or not sb:
        return Difference(None, None, 0)
    va, vb = statistic(sa), statistic(sb)
    diff = None if va is None or vb is None else vb - va
    rng = np.random.default_rng(seed)
    ia = rng.integers(0, len(sa), size=(n_boot, len(sa)))
    ib = rng.integers(0, len(sb), size=(n_boot, len(sb)))
    boots = _boot(sb, ib, statistic) - _boot(sa, ia, statistic)
    boots = boots[np.isfinite(boots)]
    if diff is None or not len(boots):
        return Difference(diff, None, min(len(sa), len(sb)))
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return Difference(diff, (float(lo), float(hi)), min(len(sa), len(sb)))


def _boot(samples: Sequence[Any], idx: np.ndarray, statistic: Callable) -> np.ndarray:
    if statistic is ratio:
        return _ratio_boot(samples, idx)
    if isinstance(statistic, quantile):
        return statistic.boot(samples, idx)
    return np.array([_nan(statistic([samples[i] for i in row])) for row in idx])


def mover(a: Mapping[str, Any], b: Mapping[str, Any]) -> Difference:
    """The MOVER 95% interval of ``b - a`` from two independent estimates' own intervals
    (``metrics.json`` entries; for two Wilson intervals this is Newcombe's hybrid score
    interval); ``n`` is the smaller n."""
    va, vb = a.get("value"), b.get("value")
    n = int(min(a.get("n") or 0, b.get("n") or 0))
    if va is None or vb is None:
        return Difference(None, None, n)
    diff = vb - va
    ca, cb = a.get("ci95"), b.get("ci95")
    if not ca or not cb:
        return Difference(diff, None, n)
    lo = diff - math.sqrt((vb - cb[0]) ** 2 + (ca[1] - va) ** 2)
    hi = diff + math.sqrt((cb[1] - vb) ** 2 + (va - ca[0]) ** 2)
    return Difference(diff, (lo, hi), n)


def difference(
    base: Any, other: Any, base_doc: Mapping[str, Any] | None, other_doc: Mapping[str, Any] | None
) -> tuple[Difference | None, str]:
    """(the difference ``other - base`` of one metric, the test used: paired | unpaired |
    mover); ``base``/``other``: the ``Metric`` recomputed from each run's records (None when the
    run kept none), ``*_doc``: the runs' ``metrics.json`` entries."""
    if base is not None and other is not None and base.applies and other.applies:
        if base.samples and other.samples:
            shared = set(base.samples) & set(other.samples)
            if len(shared) >= 2:
                return paired_bootstrap(base.samples, other.samples, other.statistic), PAIRED
            return unpaired_bootstrap(base.samples, other.samples, other.statistic), UNPAIRED
        return None, ""
    if base_doc and other_doc and base_doc.get("value") is not None:
        if other_doc.get("value") is not None and (base is None or other is None):
            return mover(base_doc, other_doc), MOVER
    return None, ""


# ---------------------------------------------------------------------------------- tables
@dataclass
class AblationRow:
    """One row of an ablation table: its label, the run it shows and, for a variant, the
    differences to the reference (metric -> (Difference, test))."""

    label: str
    run: Any
    reference: bool
    diffs: dict[str, tuple[Difference, str]]


def matching(runs: Sequence[Any]) -> list[tuple[Ablation, list[AblationRow]]]:
    """The ablations whose reference and at least one variant are among ``runs`` (model runs,
    read by ``report.load_run``), each with its rows: the reference (the first ``ellsa`` model
    run), then each variant run in the order given."""
    model_runs = [r for r in runs if _policy(r) == "model"]
    found = []
    for ab in ABLATIONS:
        base = next((r for r in model_runs if _experiment(r) == ab.base), None)
        variants = [r for r in model_runs if _experiment(r) in ab.variants]
        if base is None or not variants:
            continue
        bm = _objects(base)
        rows = [AblationRow(ab.base_label, base, True, {})]
        for r in variants:
            om = _objects(r)
            diffs = {}
            for name in set(_metric_names(base)) | set(_metric_names(r)):
                d, test = difference(
                    bm.get(name) if bm is not None else None,
                    om.get(name) if om is not None else None,
                    base.doc.get("metrics", {}).get(name),
                    r.doc.get("metrics", {}).get(name),
                )
                if d is not None:
                    diffs[name] = (d, test)
            label = ab.variants[_experiment(r)]
            rows.append(AblationRow(label, r, False, diffs))
        _disambiguate(rows)
        found.append((ab, rows))
    return found


def _experiment(run: Any) -> str | None:
    return run.plan.get("experiment") or run.doc.get("experiment")


def _policy(run: Any) -> str:
    return (run.plan.get("settings") or {}).get("policy", "model")


def _metric_names(run: Any) -> list[str]:
    return list(run.doc.get("metrics", {}))


def _objects(run: Any) -> dict[str, Any] | None:
    """The run's metrics recomputed from its records (None: it kept none)."""
    return run.objects() if run.episodes else None


def _disambiguate(rows: list[AblationRow]) -> None:
    """Two runs of one experiment (dense from the speech and from the action expert, two
    checkpoints): each row also names its folder."""
    seen: dict[str, int] = {}
    for r in rows:
        seen[r.label] = seen.get(r.label, 0) + 1
    for r in rows:
        if seen[r.label] > 1:
            r.label = f"{r.label} [{r.run.label or r.run.path.name}]"


def _cell(name: str, m: Mapping[str, Any] | None, na: bool, diff: tuple | None) -> str:
    from .cells import _percent, format_value

    cell = format_value(name, m, na)
    if diff is None or m is None or diff[0].diff is None:
        return cell
    d, test = diff
    kind = m.get("kind", "mean")
    scale, unit = (100.0, " pp") if _percent(name, kind) else (1.0, "")
    if name.endswith("_ms_p50") or name.endswith("_ms_p90"):
        body = f"{scale * d.diff:+.0f}"
        ci = f" [{d.ci95[0]:+.0f}, {d.ci95[1]:+.0f}]" if d.ci95 else ""
    else:
        body = f"{scale * d.diff:+.1f}{unit}"
        ci = f" [{scale * d.ci95[0]:+.1f}, {scale * d.ci95[1]:+.1f}]" if d.ci95 else ""
    mark = "" if d.significant else " n.s."
    return f"{cell}; Δ {body}{ci}{mark}{MARK.get(test, '')}"


def _columns(cols: Sequence[Column], rows: Sequence[AblationRow]) -> list[Column]:
    from .cells import SUITE_ORDER

    names = {n for r in rows for n in r.run.doc.get("metrics", {})}
    out: list[Column] = []
    for header, name in cols:
        if not name.endswith("/*"):
            out.append((header, name))
            continue
        prefix = name[:-1]
        found = {n[len(prefix) :] for n in names if n.startswith(prefix)}
        found = {s for s in found if "/" not in s}
        order = [s for s in SUITE_ORDER if s in found] + sorted(found - set(SUITE_ORDER))
        out += [(f"{header}: {s}" if header else s.upper(), prefix + s) for s in order]
    return out


def _na(run: Any) -> set[str]:
    objs = _objects(run)
    return set() if objs is None else {n for n, m in objs.items() if not m.applies}


def ablation_tables(runs: Sequence[Any]) -> tuple[str, list[dict[str, Any]]]:
    """The markdown of every matching ablation table and its CSV rows (one per row and metric)."""
    parts_md, csv_rows = [], []
    for ab, rows in matching(runs):
        lines = [f"### {ab.title}", ""]
        for letter, (title, cols) in zip("abcdefgh", ab.parts):
            cols = [c for c in _columns(cols, rows) if any(_has(r, c[1]) for r in rows)]
            shown = [r for r in rows if any(_has(r, n) for _, n in cols)]
            if len(shown) < 2 or not any(not r.reference for r in shown):
                continue  # the reference alone, or a variant without these metrics
            in_part = {n for _, n in cols}
            gaps = [g for g in ab.gaps if {g[1], g[2]} <= in_part]
            head = ["model", *[h for h, _ in cols], *[g[0] for g in gaps]]
            lines += [f"({letter}) {title}", "", "| " + " | ".join(head) + " |"]
            lines.append("|" + "---|" * len(head))
            for r in shown:
                metrics = r.run.doc.get("metrics", {})
                na = _na(r.run)
                cells = [f"**{r.label}**" if r.reference else r.label]
                for _, name in cols:
                    m = metrics.get(name)
                    diff = r.diffs.get(name)
                    cells.append(_cell(name, m, name in na, diff))
                    csv_rows.append(_csv_row(ab, title, r, name, m, diff))
                for _, alone, swa in gaps:
                    cells.append(_gap(metrics.get(alone), metrics.get(swa)))
                lines.append("| " + " | ".join(cells) + " |")
            lines.append("")
        parts_md.append("\n".join(lines).rstrip())
    if not parts_md:
        return "", []
    md = "\n\n".join(["## Ablations (the paper's appendix tables)", FOOTNOTE, *parts_md])
    return md, csv_rows


def _names(row: AblationRow) -> set[str]:
    return set(row.run.doc.get("metrics", {}))


def _has(row: AblationRow, name: str) -> bool:
    """The run measured ``name`` (a value, or n/a for its policy)."""
    m = row.run.doc.get("metrics", {}).get(name)
    return m is not None and (m.get("value") is not None or name in _na(row.run))


def _gap(alone: Mapping[str, Any] | None, swa: Mapping[str, Any] | None) -> str:
    """The paper's relative change from alone to while-acting, (swa - alone) / alone."""
    a = None if alone is None else alone.get("value")
    b = None if swa is None else swa.get("value")
    if a is None or b is None or a == 0:
        return "-"
    return f"{100 * (b - a) / a:+.1f}%"


def _csv_row(ab, part, row, name, m, diff) -> dict[str, Any]:
    from .cells import difference_columns, metric_columns

    d, test = diff if diff is not None else (None, "")
    return {
        "ablation": ab.key,
        "table": part,
        "model": row.label,
        "reference": row.reference,
        "run": str(row.run.path),
        "experiment": _experiment(row.run),
        "metric": name,
        **metric_columns(m),
        **difference_columns(d, "diff", "n_compared"),
        "test": test or None,
        "significant": None if d is None else d.significant,
    }
