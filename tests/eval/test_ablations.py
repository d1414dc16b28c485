"""sa-moe report's ablation tables on hand-made runs: the rows, the intervals (paired, unpaired,
MOVER) and the not-significant marker, with the numbers worked out."""

from __future__ import annotations

import csv
import math

import pytest

from sa_moe.eval.ablations import mover, unpaired_bootstrap
from sa_moe.eval.records import Reference
from sa_moe.eval.report import compare, write_comparison
from sa_moe.eval.stats import paired_bootstrap, wilson

from .handmade import acting_episodes, make_episode, qa_episodes, write_eval

ELLSA_ACT = [1] * 18 + [0] * 2  # 90% on seeds 0..19
ELLSA_QA = [1] * 7 + [0] * 3  # 70% on seeds 0..9


def ellsa(path, **kw):
    return write_eval(path, "ellsa", acting_episodes(ELLSA_ACT) + qa_episodes(ELLSA_QA), **kw)


def table(md: str, title: str, part: str) -> dict[str, list[str]]:
    """The rows (model -> cells) of sub-table ``part`` of the ablation table ``title``."""
    section = md.split(f"### {title}")[1].split("\n### ")[0]
    body = section.split(part)[1].split("\n\n(")[0]
    rows = [ln for ln in body.splitlines() if ln.startswith("| ") and not ln.startswith("| model")]
    return {r.split(" | ")[0][2:].strip("*"): r.strip("| ").split(" | ")[1:] for r in rows}


def csv_rows(path) -> list[dict[str, str]]:
    return list(csv.DictReader(open(path)))


def test_dense_ablation_rows_paired_intervals_and_the_ns_marker(tmp_path):
    ellsa(tmp_path / "ellsa")
    dense_qa = [1] * 6 + [0] * 4  # differs from ELLSA_QA on seed 6 only
    write_eval(
        tmp_path / "dense", "dense", acting_episodes([1] * 6 + [0] * 14) + qa_episodes(dense_qa)
    )
    paths = write_comparison([tmp_path / "dense", tmp_path / "ellsa"], tmp_path / "cmp")
    md = paths["report"].read_text()
    title = "SA-MoE vs one dense model"
    acting = table(md, title, "(b) Robot manipulation")
    assert list(acting) == [
        "SA-MoE (ellsa)",
        "Dense (dense)",
    ]  # the reference first, whatever the order
    assert acting["SA-MoE (ellsa)"] == ["90.0% [69.9-97.2] n=20"] * 2  # SPATIAL, Average
    # 6/20 - 18/20 on the same 20 seeds: every replicate differs by -12..-4 episodes of 20
    assert acting["Dense (dense)"][0] == "30.0% [14.5-51.9] n=20; Δ -60.0 pp [-80.0, -40.0]"
    speech = table(md, title, "(a) Speech interaction")
    # one episode of 10 differs: the replicates that do not draw it differ by 0 -> n.s.
    assert speech["Dense (dense)"] == ["60.0% [31.3-83.2] n=10; Δ -10.0 pp [-30.0, +0.0] n.s."]
    assert "ASR WER" not in md.split(title)[1].split("###")[0]  # no run evaluated asr
    # the CSV holds the same numbers, from the paired bootstrap over the shared seeds
    _, _, runs = compare([tmp_path / "ellsa", tmp_path / "dense"])
    base, dense = (r.objects()["acting/success"] for r in runs)
    d = paired_bootstrap(base.samples, dense.samples)
    rows = {(r["model"], r["metric"]): r for r in csv_rows(paths["ablations_csv"])}
    row = rows[("Dense (dense)", "acting/success")]
    assert row["test"] == "paired" and row["significant"] == "True" and row["n_compared"] == "20"
    assert float(row["diff"]) == pytest.approx(-0.6) == pytest.approx(d.diff)
    assert (float(row["diff_lo"]), float(row["diff_hi"])) == pytest.approx(d.ci95)
    assert d.ci95 == pytest.approx((-0.8, -0.4))
    qa = rows[("Dense (dense)", "speech/qa_accuracy")]
    assert qa["significant"] == "False" and float(qa["diff_hi"]) == pytest.approx(0.0)
    assert rows[("SA-MoE (ellsa)", "acting/success")]["diff"] == ""  # the reference row
    assert paths["ablations_plot"].stat().st_size > 1000


def test_unshared_episodes_fall_back_to_the_unpaired_bootstrap(tmp_path):
    ellsa(tmp_path / "ellsa")
    act = [1] * 12 + [0] * 8
    write_eval(
        tmp_path / "b048", "ellsa_block048", acting_episodes(act, seed0=100), block_seconds=0.48
    )
    write_eval(tmp_path / "same", "ellsa_block048", acting_episodes(act), block_seconds=0.48)
    md = write_comparison([tmp_path / "ellsa", tmp_path / "b048"], tmp_path / "u")["report"]
    rows = table(md.read_text(), "Time block duration", "(b) Robot manipulation")
    _, _, runs = compare([tmp_path / "ellsa", tmp_path / "b048", tmp_path / "same"])
    a, b, same = (r.objects()["acting/success"] for r in runs)
    d = unpaired_bootstrap(a.samples, b.samples)
    lo, hi = d.ci95
    assert rows["0.48 s (ellsa_block048)"][1] == (
        f"60.0% [38.7-78.1] n=20; Δ -30.0 pp [{100 * lo:+.1f}, {100 * hi:+.1f}]†"
    )
    assert (round(100 * lo, 1), round(100 * hi, 1)) == (-55.0, -5.0)
    # the same outcomes on the shared seeds: the paired interval is narrower
    p = paired_bootstrap(a.samples, same.samples)
    assert p.diff == pytest.approx(d.diff) and p.ci95[1] - p.ci95[0] < hi - lo
    assert "(c) Per-block latency" not in md.read_text()  # no run has a cost metric


def test_runs_without_records_get_the_mover_interval(tmp_path):
    ellsa(tmp_path / "ellsa")
    write_eval(tmp_path / "sva", "ellsa_sva", acting_episodes([1] * 17 + [0] * 3), records=False)
    md = write_comparison([tmp_path / "ellsa", tmp_path / "sva"], tmp_path / "m")["report"]
    rows = table(md.read_text(), "Number of experts", "(b) Robot manipulation")
    assert "(a) Speech interaction" not in md.read_text().split("Number of experts")[1]
    # Newcombe's interval from the two Wilson intervals: 17/20 - 18/20
    (l1, u1), (l2, u2) = wilson(18, 20), wilson(17, 20)
    lo = -0.05 - math.sqrt((0.85 - l2) ** 2 + (u1 - 0.9) ** 2)
    hi = -0.05 + math.sqrt((u2 - 0.85) ** 2 + (0.9 - l1) ** 2)
    assert (round(100 * lo, 1), round(100 * hi, 1)) == (-27.2, 17.3)
    assert rows["3 (Speech, Vision, Action)"][1] == (
        "85.0% [64.0-94.8] n=20; Δ -5.0 pp [-27.2, +17.3] n.s.‡"
    )
    d = mover({"value": 0.9, "ci95": [l1, u1], "n": 20}, {"value": 0.85, "ci95": [l2, u2], "n": 20})
    assert d.ci95 == pytest.approx((lo, hi)) and not d.significant


def swa_episodes(correct, successes):
    lines = [
        ("put the bowl on the plate", 0.5, 2.0, "instruction"),
        ("What is seven plus five?", 4.0, 5.5, "query"),
    ]
    refs = [Reference("Twelve.", "answer", 1)]
    return [
        make_episode(
            "speaking_while_acting",
            lines,
            said={6.0: "twelve" if ok else "eleven"},
            references=refs,
            fields={"accepted": ["twelve"]},
            success=bool(s),
            suite="spatial",
            seed=i,
            index=i,
            acting=[(3.0, 9.0)],
        )
        for i, (ok, s) in enumerate(zip(correct, successes))
    ]


def test_multirun_sweep_individual_experts_and_the_encoder_gap(tmp_path, capsys):
    from sa_moe.cli import main

    sweep = tmp_path / "multirun" / "2026-12-17" / "10-00-00"
    sweep.mkdir(parents=True)
    (sweep / "multirun.yaml").write_text("hydra:\n  mode: MULTIRUN\n")
    swa = swa_episodes([1] * 5 + [0] * 5, [1] * 8 + [0] * 2)
    write_eval(sweep / "0", "ellsa", acting_episodes(ELLSA_ACT) + qa_episodes(ELLSA_QA) + swa)
    write_eval(sweep / "1", "speech_alone", qa_episodes([1] * 8 + [0] * 2))
    write_eval(sweep / "2", "action_alone", acting_episodes([1] * 19 + [0]))
    swap = swa_episodes([1] * 7 + [0] * 3, [1] * 9 + [0])
    write_eval(
        sweep / "10",
        "ellsa_encoder_swap",
        acting_episodes(ELLSA_ACT) + qa_episodes(ELLSA_QA) + swap,
    )
    write_eval(sweep / "3", "ellsa", acting_episodes([0] * 20), policy="noop")  # a baseline
    out = tmp_path / "cmp"
    assert main(["report", str(sweep), f"out={out}"]) == 0, capsys.readouterr().err
    md = (out / "report.md").read_text()
    # every job, in job order (10 after 3)
    order = [md.index(f"`{sweep / j}`") for j in ("0", "1", "2", "3", "10")]
    assert order == sorted(order)
    title = "Joined vs individual experts"
    speech = table(md, title, "(a) Speech interaction")
    acting = table(md, title, "(b) Robot manipulation")
    assert list(speech) == ["SA-MoE (ellsa)", "Speech expert (speech_alone)"]  # each on its metrics
    assert list(acting) == ["SA-MoE (ellsa)", "Action expert (action_alone)"]
    assert speech["Speech expert (speech_alone)"][0].startswith(
        "80.0% [49.0-94.3] n=10; Δ +10.0 pp"
    )
    assert acting["Action expert (action_alone)"][1].endswith("n.s.")  # 19/20 vs 18/20
    enc = table(md, "Speech encoder", "(a) Speech interaction (S2T): speaking alone")
    # the paper's gap: (while acting - alone) / alone, within each row
    assert enc["streaming Mamba (ellsa)"][-1] == "-28.6%"  # 50% vs 70%
    assert enc["causal Transformer (ellsa_encoder_swap)"][-1] == "+0.0%"  # 70% vs 70%
    # 2 of 10 episodes differ (+1 each): a replicate draws Binomial(10, 0.2) of them, 5 at 97.5%
    assert "Δ +20.0 pp [+0.0, +50.0] n.s." in enc["causal Transformer (ellsa_encoder_swap)"][1]
    acting_enc = table(md, "Speech encoder", "(b) Robot manipulation")
    assert acting_enc["causal Transformer (ellsa_encoder_swap)"][-1] == "+0.0%"  # 90% vs 90%
    assert "noop" not in md.split("## Ablations")[1]  # a baseline is no ablation row
    rows = csv_rows(out / "ablations.csv")
    assert {r["ablation"] for r in rows} == {"experts_alone", "encoder"}
    assert all(r["test"] in ("paired", "") for r in rows)


def test_no_ablation_table_without_the_reference_model(tmp_path):
    write_eval(tmp_path / "dense", "dense", acting_episodes([1] * 6 + [0] * 14))
    write_eval(tmp_path / "sa", "speech_alone", qa_episodes([1] * 8 + [0] * 2))
    paths = write_comparison([tmp_path / "dense", tmp_path / "sa"], tmp_path / "c")
    assert "## Ablations" not in paths["report"].read_text() and "ablations_csv" not in paths
