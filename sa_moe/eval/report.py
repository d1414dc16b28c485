"""Reports a person reads: ``out/report.md`` of one evaluation, and ``sa-moe report`` putting
several side by side (markdown + CSV + one plot).

Tables are shaped like the paper's: one row per run, one column per benchmark (suite, dataset,
defect kind); a cell is the value with its 95% interval and n. In a comparison every run after
the first also shows its difference to the first on the episodes both ran (paired bootstrap on
shared seeds), marked ``n.s.`` where that interval contains 0. ``n/a``: the policy cannot be
scored on it (the scripted demonstrator on speech); ``-``: not evaluated. Runs that form the
paper's ablation pairs also get the ablation tables (``sa_moe.eval.ablations``); a run's report
links the GIFs of the records that keep frames (``sa_moe.eval.gifs``).
"""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .cells import (  # noqa: F401
    SUITE_ORDER,
    _num,
    _percent,
    difference_columns,
    format_value,
    metric_columns,
)
from .errors import EvalError
from .records import RUN_FORMAT, EvalEpisode, read_episode
from .stats import Difference, paired_bootstrap

Column = tuple[str, str]  # (header, metric name); a name ending in "/*": one column per suite

TABLES: tuple[tuple[str, tuple[Column, ...]], ...] = (
    (
        "Speech interaction (paper Table 1; QA scored by the judge below)",
        (
            ("ASR WER", "speech/asr_wer"),
            ("QA S2T", "speech/qa_accuracy"),
            ("QA S2S", "speech_out/s2s_qa_accuracy"),
        ),
    ),
    (
        "Robot manipulation: success rate (Table 2)",
        (("", "acting/success/*"), ("Average", "acting/success")),
    ),
    (
        "Dialogue turn-taking (Table 3a)",
        (
            ("ASR", "duplex/turn_taking/asr"),
            ("Spoken QA", "duplex/turn_taking/spoken_qa"),
            ("All", "duplex/turn_taking"),
            ("Delay [s]", "duplex/response_delay_s"),
        ),
    ),
    (
        "Action turn-taking and rejection (Table 3b)",
        (
            ("", "duplex/action_turn_taking/*"),
            ("All", "duplex/action_turn_taking"),
            ("Defective instruction", "duplex/rejection"),
        ),
    ),
    (
        "Defective-instruction rejection per kind",
        (
            ("", "duplex/rejection/*"),
            ("False refusals (valid instructions)", "duplex/false_refusal"),
        ),
    ),
    (
        "Speech while acting (Table 3c)",
        (
            ("General question: turn-taking", "swa/turn_taking"),
            ("Interruptive command: barge-in", "duplex/barge_in"),
            ("No speech: silence", "duplex/silence_control"),
        ),
    ),
    (
        "Speaking while acting (Table 4)",
        (
            ("QA S2T", "swa/qa_accuracy"),
            ("", "swa/success/*"),
            ("Success", "swa/success"),
            ("Both", "swa/joint"),
        ),
    ),
    ("Context-grounded VQA", (("Accuracy", "vqa/accuracy"),)),
    (
        "Speech output: the model's voice transcribed by the ASR judge (issue 16)",
        (
            ("QA S2S", "speech_out/s2s_qa_accuracy"),
            ("WER model voice", "speech_out/wer_model"),
            ("WER espeak cascade", "speech_out/wer_cascade"),
            ("WER espeak reference (judge floor)", "speech_out/wer_espeak"),
            ("MCD vs espeak [dB]", "speech_out/mcd_db"),
        ),
    ),
    (
        "CALVIN chains: tasks completed in a row",
        tuple((str(i), f"chain/sr_{i}") for i in range(1, 6)) + (("Avg. len", "chain/avg_len"),),
    ),
    (
        "Cost per block",
        (
            ("total p50 [ms]", "cost/latency_total_ms_p50"),
            ("total p90 [ms]", "cost/latency_total_ms_p90"),
            ("encode p50", "cost/latency_encode_ms_p50"),
            ("prefill p50", "cost/latency_prefill_ms_p50"),
            ("decode p50", "cost/latency_decode_ms_p50"),
            ("RTF p50", "cost/rtf_p50"),
            ("RTF p90", "cost/rtf_p90"),
            ("Overrun blocks", "cost/overrun_rate"),
        ),
    ),
)


def _diff(name: str, kind: str, d: Difference | None) -> str:
    if d is None or d.diff is None:
        return ""
    scale, unit = (100.0, " pp") if _percent(name, kind) else (1.0, "")
    mark = "" if d.significant else " n.s."
    return f"; Δ {scale * d.diff:+.1f}{unit}{mark}"


# ---------------------------------------------------------------------------------- runs
@dataclass
class RunView:
    """One evaluation as a report shows it: a label, its metrics (``metrics.json``'s), and the
    differences to the first run of a comparison (metric -> ``Difference``), the metrics that do
    not apply to its policy (``na``)."""

    label: str
    metrics: dict[str, Any]
    diffs: dict[str, Difference] = field(default_factory=dict)
    na: set[str] = field(default_factory=set)


def _columns(cols: Sequence[Column], runs: Sequence[RunView]) -> list[Column]:
    out: list[Column] = []
    names = {n for r in runs for n in r.metrics}
    for header, name in cols:
        if name.endswith("/*"):
            prefix = name[:-1]
            found = {
                n[len(prefix) :]
                for n in names
                if n.startswith(prefix) and "/" not in n[len(prefix) :]
            }
            order = [s for s in SUITE_ORDER if s in found] + sorted(found - set(SUITE_ORDER))
            out += [(s, prefix + s) for s in order]
        else:
            out.append((header, name))
    return out


def tables_markdown(runs: Sequence[RunView]) -> str:
    """Every table with at least one evaluated metric, one row per run."""
    parts = []
    names = {n for r in runs for n in r.metrics}
    for title, cols in TABLES:
        cols = _columns(cols, runs)
        if not any(name in names for _, name in cols):
            continue
        head = ["run", *[h for h, _ in cols]]
        lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in runs:
            cells = [r.label]
            for _, name in cols:
                m = r.metrics.get(name)
                cell = format_value(name, m, name in r.na)
                if m is not None:
                    cell += _diff(name, m["kind"], r.diffs.get(name))
                cells.append(cell)
            lines.append("| " + " | ".join(cells) + " |")
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


# ---------------------------------------------------------------------------------- one run
def _judge_note(judge: str) -> str:
    if judge == "containment":
        return (
            "QA and context-VQA answers scored by normalised containment (lower case, punctuation "
            "and articles removed, an accepted form contained as whole words; FACTS.md)"
        )
    return f"QA and context-VQA answers scored by the judge {judge}"


def write_report(
    out: Path,
    plan: Any,
    episodes: Sequence[EvalEpisode],
    metrics: Mapping[str, Mapping[str, Any]],
    *,
    na: Sequence[str] = (),
    plots: bool = True,
    judge: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """``out/report.md`` of one evaluation from its ``metrics.json`` metrics, and the plots it
    links (``plots``); ``na``: the metrics that do not apply to the policy; ``judge``: the ASR
    judge (``metrics.json``'s ``asr_judge``); returns the paths."""
    from .gifs import write_gifs
    from .plots import write_plots
    from .speech_out import judge_note

    out = Path(out)
    label = f"{plan.experiment} ({plan.settings.policy})"
    view = RunView(label, dict(metrics), na=set(na))
    gifs = write_gifs(out, episodes) if plots else []
    plots = write_plots(out, episodes, view.metrics) if plots else []
    seeds = sorted({e.seed for e in episodes})
    crashed = [e for e in episodes if e.error]
    voiced = [e for e in episodes if e.speech_out]
    voice_note = judge_note(judge, len(voiced))
    lines = [
        f"# Evaluation: {plan.experiment}",
        "",
        f"- policy: **{plan.settings.policy}**; checkpoint: {plan.settings.checkpoint if plan.settings.policy == 'model' else '-'}",
        f"- split {plan.split}, {plan.episodes} episode(s) per task, seeds "
        f"{seeds[0] if seeds else '-'}..{seeds[-1] if seeds else '-'} (seed_offset {plan.seed_offset}); "
        f"env {plan.env}; {plan.block_seconds:g} s blocks; tasks: {', '.join(plan.tasks)}",
        f"- {_judge_note(plan.judge)}; times in seconds (1 s turn-taking and barge-in deadlines)",
        *([f"- {voice_note}"] if voice_note else []),
        "- cells: value [95% interval] n (Wilson for rates, bootstrap for means and latencies); "
        "n/a: does not apply to this policy; -: not evaluated",
        f"- {len(episodes)} episode(s), {len(crashed)} crashed; records in `episodes/`, numbers "
        "in `metrics.json`",
        "",
        tables_markdown([view]),
    ]
    if plots:
        lines += ["", "## Plots", ""]
        lines += [f"![{p.stem}]({p.relative_to(out).as_posix()})" for p in plots]
    if gifs:
        lines += ["", "## Episode GIFs", "",
                  "The front camera at the end of each block, with what was heard and said in it "
                  "(the first episodes of each task keep a downsampled frame strip).", ""]  # fmt: skip
        for p in gifs:
            name = p.stem.removeprefix("episode-")
            lines.append(f"[![{name}]({p.relative_to(out).as_posix()})](episodes/{name}.json)")
    if voiced:
        lines += ["", *voice_table(voiced)]
    if crashed:
        lines += ["", "## Crashed episodes", ""]
        for e in crashed:
            first = (e.error or "").splitlines()[0]
            lines.append(f"- [{e.name}](episodes/{e.name}.json) (seed {e.seed}): {first}")
    lines += [
        "",
        "## Episodes",
        "",
        "| episode | seed | success | ended by | said (first words) |",
        "|---|---|---|---|---|",
    ]
    for e in episodes:
        said = " / ".join(b.said.strip() for b in e.blocks if b.said.strip())
        said = (said[:60] + "...") if len(said) > 60 else said
        succ = "-" if e.success is None else ("yes" if e.success else "no")
        if e.chain_completed is not None:
            succ = f"{e.chain_completed}/5"
        said = said.replace("|", "\\|").replace("\n", " ")
        lines.append(
            f"| [{e.name}](episodes/{e.name}.json) | {e.seed} | {succ} | {e.ended_by} | {said} |"
        )
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return {"report": path, **{f"plot_{p.stem}": p for p in [*plots, *gifs]}}


def _cell(text: Any, limit: int = 60) -> str:
    t = "" if text is None else str(text)
    t = (t[:limit] + "...") if len(t) > limit else t
    return t.replace("|", "\\|").replace("\n", " ")


def voice_table(voiced: Sequence[EvalEpisode]) -> list[str]:
    """The report's per-episode speech-output section: the voice, what was said and what the
    ASR judge heard in it (the model's voice, the cascade, the espeak reference), the MCD."""
    lines = [
        "## Speech output",
        "",
        "| episode | voice | said | judge heard (model voice) | (cascade) | (espeak reference) "
        "| MCD [dB] |",
        "|---|---|---|---|---|---|---|",
    ]
    for e in voiced:
        so = e.speech_out or {}
        heard = so.get("transcripts") or {}
        mcd = so.get("mcd_db")
        cells = [
            f"[{e.name}](episodes/{e.name}.json)",
            f"[wav]({so.get('wav')})" if so.get("wav") else "-",
            _cell(so.get("words")),
            *(_cell(heard.get(k)) if k in heard else "-" for k in ("model", "cascade", "espeak")),
            "-" if mcd is None else f"{mcd:.2f}",
        ]
        if so.get("error"):
            cells[3] = "error: " + _cell(str(so["error"]).splitlines()[0])
        lines.append("| " + " | ".join(cells) + " |")
    return lines


# ---------------------------------------------------------------------------------- comparisons
@dataclass
class Run:
    """An evaluation read back from disk: its folder, metrics document, plan and records."""

    path: Path
    doc: dict[str, Any]
    plan: dict[str, Any]
    episodes: list[EvalEpisode]
    label: str = ""
    _objects: dict[str, Any] | None = field(default=None, repr=False)

    def metric_objects(self) -> dict[str, Any]:
        """The metrics recomputed from the records (their per-episode samples pair runs)."""
        from .metrics import compute_metrics, resolve_judge

        tasks = self.plan.get("tasks") or sorted({e.task for e in self.episodes})
        policy = (self.plan.get("settings") or {}).get("policy", "model")
        judge = resolve_judge(self.plan.get("judge", "containment"))
        asr = self.plan.get("asr_judge")
        return compute_metrics(self.episodes, tasks, policy=policy, judge=judge, asr_judge=asr)

    def objects(self) -> dict[str, Any]:
        """``metric_objects()``, computed once."""
        if self._objects is None:
            self._objects = self.metric_objects()
        return self._objects


def find_runs(paths: Sequence[str | Path]) -> list[Path]:
    """The ``metrics.json`` files under ``paths``: a file itself, ``DIR/metrics.json``, else every
    ``**/eval/metrics.json`` (a pipeline), else every ``**/metrics.json`` (a Hydra multirun: the
    sweep directory with ``multirun.yaml`` and one numbered directory per job, taken in job
    order, ``2`` before ``10``)."""
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_file():
            found.append(p)
        elif (p / "metrics.json").is_file():
            found.append(p / "metrics.json")
        elif p.is_dir():
            hits = sorted(p.glob("**/eval/metrics.json"), key=_job_order)
            hits = hits or sorted(p.glob("**/metrics.json"), key=_job_order)
            hits = [h for h in hits if _is_metrics(h)]
            if not hits:
                raise EvalError(
                    f"{p}: no evaluation found (no metrics.json below it); run sa-moe eval out={p}"
                )
            found += hits
        else:
            raise EvalError(f"{p}: no such file or directory; give evaluation out directories")
    return list(dict.fromkeys(found))


def _job_order(path: Path) -> tuple:
    """Sort key: path parts, numbers as numbers (Hydra's job directories 0, 1, ..., 10)."""
    return tuple((0, int(x), "") if x.isdigit() else (1, 0, x) for x in path.parts)


def _is_metrics(path: Path) -> bool:
    try:
        return json.loads(path.read_text()).get("format") == "sa-moe.metrics/1"
    except (OSError, json.JSONDecodeError):
        return False


def load_run(metrics_path: Path) -> Run:
    """The evaluation whose ``metrics.json`` is ``metrics_path`` (with its records, if kept)."""
    try:
        doc = json.loads(Path(metrics_path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise EvalError(f"{metrics_path}: cannot be read ({exc})") from None
    if doc.get("format") != "sa-moe.metrics/1":
        raise EvalError(f"{metrics_path}: format {doc.get('format')!r} is not 'sa-moe.metrics/1'")
    folder = Path(metrics_path).parent
    run_file = folder / "run.json"
    run_doc = json.loads(run_file.read_text()) if run_file.is_file() else {}
    if run_doc.get("format", RUN_FORMAT) != RUN_FORMAT:
        raise EvalError(f"{run_file}: format {run_doc.get('format')!r} is not {RUN_FORMAT!r}")
    plan = run_doc.get("plan", {})
    eps = [read_episode(p) for p in sorted((folder / "episodes").glob("*.json"))]
    return Run(folder, doc, plan, eps)


def _labels(runs: Sequence[Run]) -> list[str]:
    keys = ("experiment", "policy", "block_seconds", "checkpoint", "split", "seed_offset")

    def value(r: Run, k: str) -> Any:
        if k in ("policy", "checkpoint"):
            return (r.plan.get("settings") or {}).get(k)
        return r.plan.get(k, r.doc.get(k))

    differ = [k for k in keys if len({json.dumps(value(r, k)) for r in runs}) > 1]
    labels = []
    for r in runs:
        parts = [
            f"{value(r, k)}" if k in ("experiment", "policy") else f"{k}={value(r, k)}"
            for k in differ
        ]
        labels.append(" ".join(parts) or r.path.name)
    if len(set(labels)) < len(labels):  # same settings: tell them apart by folder
        labels = [
            f"{lab} ({r.path.name})" if lab != r.path.name else lab for lab, r in zip(labels, runs)
        ]
        if len(set(labels)) < len(labels):
            labels = [str(r.path) for r in runs]
    return labels


def compare(paths: Sequence[str | Path]) -> tuple[list[RunView], list[dict[str, Any]], list[Run]]:
    """Read the evaluations under ``paths``: their views (with paired differences to the first)
    and the CSV rows (one per run and metric)."""
    runs = [load_run(p) for p in find_runs(paths)]
    if not runs:
        raise EvalError("sa-moe report: no evaluation given; pass RUN_DIR ...")
    for r, lab in zip(runs, _labels(runs), strict=True):
        r.label = lab
    base = runs[0].objects() if runs[0].episodes else {}
    views, rows = [], []
    for i, r in enumerate(runs):
        mine = r.objects() if r.episodes else {}
        diffs: dict[str, Difference] = {}
        if i > 0:
            for name, m in mine.items():
                b = base.get(name)
                if b is not None and m.applies and b.applies and m.samples and b.samples:
                    diffs[name] = paired_bootstrap(b.samples, m.samples, m.statistic)
        metrics = r.doc.get("metrics", {})
        na = {n for n, m in mine.items() if not m.applies}
        views.append(RunView(r.label, metrics, diffs, na))
        for name, m in metrics.items():
            d = diffs.get(name)
            rows.append(
                {
                    "run": str(r.path),
                    "label": r.label,
                    "metric": name,
                    **metric_columns(m),
                    **difference_columns(d, "diff_vs_first", "shared"),
                    "significant": None if d is None else d.significant,
                }
            )
    return views, rows, runs


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """``rows`` as CSV (the first row's keys as the header)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else ["run"])
    writer.writeheader()
    writer.writerows(rows)
    path.write_text(buf.getvalue())
    return path


def write_comparison(paths: Sequence[str | Path], out: str | Path | None = None) -> dict[str, Path]:
    """``sa-moe report``: ``report.md``, ``report.csv`` and ``report.png`` in ``out``; where the
    runs form the paper's ablation pairs (``sa_moe.eval.ablations``) also their tables in
    ``report.md``, ``ablations.csv`` and ``ablations.png`` (each difference with its interval)."""
    from .ablations import ablation_tables
    from .plots import ablation_plot, comparison_plot

    views, rows, runs = compare(paths)
    out = Path(out) if out else Path(f"runs/report/{time.strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    paths_out = {"csv": out / "report.csv", "report": out / "report.md", "plot": out / "report.png"}
    write_csv(paths_out["csv"], rows)
    plotted = comparison_plot(views, paths_out["plot"])
    ablation_md, ablation_rows = ablation_tables(runs)
    first = runs[0].label
    lines = [
        "# Comparison",
        "",
        "| run | folder | episodes | split | seeds |",
        "|---|---|---|---|---|",
    ]
    for r in runs:
        seeds = r.doc.get("seeds") or []
        span = f"{seeds[0]}..{seeds[-1]}" if seeds else "-"
        lines.append(
            f"| {r.label} | `{r.path}` | {len(r.episodes)} | {r.doc.get('split')} | {span} |"
        )
    lines += [
        "",
        f"Cells: value [95% interval] n; Δ: the difference to **{first}** on the episodes both ran "
        "(paired bootstrap over shared seeds), `n.s.` where its 95% interval contains 0.",
        "",
        tables_markdown(views),
    ]
    if plotted:
        lines += ["", "![comparison](report.png)"]
    if ablation_md:
        paths_out["ablations_csv"] = write_csv(out / "ablations.csv", ablation_rows)
        lines += ["", ablation_md]
        if ablation_plot(ablation_rows, out / "ablations.png"):
            paths_out["ablations_plot"] = out / "ablations.png"
            lines += ["", "![ablations](ablations.png)"]
    paths_out["report"].write_text("\n".join(lines) + "\n")
    if not plotted:
        paths_out.pop("plot")
    return paths_out
