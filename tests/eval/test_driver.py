"""sa-moe eval end to end: the baselines' ordering, the untrained model through the real session,
crashes recorded, resume, the spawn pool, and the CLI."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from sa_moe.eval import driver as D
from sa_moe.eval.errors import EvalError
from sa_moe.eval.records import read_episodes

from .handmade import eval_plan

SPATIAL = {"speech_manipulation": {"suites": ["spatial"]}}


plan = eval_plan


def run(p, out, plots=False, **kw):
    return D.evaluate(p, out, workers=1, progress=False, plots=plots, **kw)


def value(res, name):
    return res.metrics[name]["value"]


def check_metrics_file(path):
    doc = json.loads(path.read_text())
    assert doc["format"] == "sa-moe.metrics/1"
    assert set(doc) == {
        "format",
        "experiment",
        "checkpoint",
        "split",
        "seeds",
        "asr_judge",
        "metrics",
    }
    for name, m in doc["metrics"].items():
        assert set(m) == {"value", "n", "ci95", "kind"}, name
        assert m["kind"] in ("rate", "mean", "latency"), name
        if m["value"] is not None and m["ci95"] is not None:
            assert m["ci95"][0] - 1e-9 <= m["value"] <= m["ci95"][1] + 1e-9, name
    return doc


def test_baselines_order_scripted_high_noop_and_random_low(tmp_path):
    scores = {}
    for policy in ("scripted", "noop", "random"):
        p = plan(["speech_manipulation"], policy, params=SPATIAL)
        res = run(p, tmp_path / policy, plots=policy == "scripted")
        scores[policy] = value(res, "acting/success")
        assert not [e.error for e in res.episodes if e.error]
        assert all(len(e.blocks) > 10 for e in res.episodes)  # played out, not crashed
        check_metrics_file(res.paths["metrics"])
        assert res.metrics["cost/rtf_p50"]["value"] is None  # n/a without a model
    assert scores["scripted"] == 1.0
    assert scores["noop"] == 0.0 and scores["random"] == 0.0
    report = (tmp_path / "scripted" / "report.md").read_text()
    assert "Robot manipulation" in report and "![rates](plots/rates.png)" in report
    assert (tmp_path / "scripted" / "plots" / "timeline-speech_manipulation.png").is_file()


def test_untrained_model_runs_live_and_writes_valid_metrics(tmp_path, ellsa_cfg):
    p = plan(["spoken_qa", "barge_in"], "model", episodes=1, settings={"max_seconds": 2.0,
             "checkpoint": "none"})  # fmt: skip
    res = run(p, tmp_path / "m", cfg=ellsa_cfg)
    doc = check_metrics_file(res.paths["metrics"])
    assert doc["checkpoint"] == "none" and doc["seeds"] == [0]
    eps = {e.task: e for e in res.episodes}
    assert all(e.error is None for e in eps.values()), [e.error for e in eps.values()]
    qa, barge = eps["spoken_qa"], eps["barge_in"]
    assert qa.mode == "speech_only" and qa.prompt == "qa" and len(qa.blocks) == 2
    assert barge.env == "tabletop" and all(b.eef is not None for b in barge.blocks)
    assert all(b.realtime_factor is not None and b.latency_ms for b in qa.blocks)
    assert value(res, "cost/latency_total_ms_p50") > 0
    # deterministic per seed: the same episode again says and does the same
    again = run(p, tmp_path / "again", cfg=ellsa_cfg)
    first = {e.task: [(b.said, b.acting) for b in e.blocks] for e in res.episodes}
    assert first == {e.task: [(b.said, b.acting) for b in e.blocks] for e in again.episodes}


def test_a_crash_is_a_recorded_failure_and_resume_continues(tmp_path, monkeypatch):
    p = plan(["asr"], "noop", episodes=3)
    real = D.play

    def flaky(sc, index, **kw):
        if index == 1:
            raise RuntimeError("simulated fault")
        return real(sc, index, **kw)

    monkeypatch.setattr(D, "play", flaky)
    seen = []
    res = run(p, tmp_path, on_episode=seen.append)
    assert [s["index"] for s in seen] == [0, 1, 2]
    crashed = [e for e in res.episodes if e.error]
    assert [e.index for e in crashed] == [1] and "simulated fault" in crashed[0].error
    assert crashed[0].references and crashed[0].fields["reference"]  # still scored: a failure
    assert value(res, "eval/crashed") == pytest.approx(1 / 3)
    assert value(res, "speech/asr_wer") == 1.0  # nothing said by noop, nor by the crash
    # a killed run: one record missing -> only it is played again
    (tmp_path / "episodes" / "asr-2.json").unlink()
    monkeypatch.setattr(D, "play", real)
    seen.clear()
    res2 = run(p, tmp_path, on_episode=seen.append)
    assert [s["index"] for s in seen] == [2]
    assert len(read_episodes(tmp_path / "episodes")) == 3 and res2.metrics == res.metrics
    with pytest.raises(EvalError, match="eval.resume=false"):
        run(p, tmp_path, resume=False)
    with pytest.raises(EvalError, match="other settings"):
        run(replace(p, episodes=4), tmp_path)
    doc = json.loads((tmp_path / "run.json").read_text())
    assert doc["format"] == "sa-moe.eval-run/1"
    (tmp_path / "run.json").write_text(json.dumps({**doc, "format": "sa-moe.eval-run/9"}))
    with pytest.raises(EvalError, match=r"'sa-moe.eval-run/9', not 'sa-moe.eval-run/1'"):
        run(p, tmp_path)
    from sa_moe.eval.report import load_run

    with pytest.raises(EvalError, match=r"run.json: format 'sa-moe.eval-run/9' is not"):
        load_run(tmp_path / "metrics.json")  # sa-moe report refuses it too


def test_plans_are_checked_before_anything_runs(tmp_path):
    with pytest.raises(EvalError, match="env=playtable"):
        D.check_plan(plan(["calvin_chain"], "noop"))
    with pytest.raises(EvalError, match="eval.policy"):
        D.check_plan(plan(["asr"], "oracle"))
    with pytest.raises(Exception, match="past the split's range"):
        D.check_plan(plan(["asr"], "noop", seed_offset=99_999))
    with pytest.raises(Exception, match="did you mean"):
        D.check_plan(plan(["asrr"], "noop"))
    with pytest.raises(Exception, match="unknown suite"):
        D.evaluate(plan(["speech_manipulation"], "noop", params={"speech_manipulation":
                   {"suites": ["kitchen"]}}), tmp_path, workers=1, progress=False)  # fmt: skip
    assert not (tmp_path / "run.json").exists()
    assert D.default_tasks("tabletop")[:3] == ["asr", "spoken_qa", "speech_manipulation"]
    assert "calvin_chain" in D.default_tasks("playtable")
    assert "calvin_chain" not in D.default_tasks("tabletop")
    assert [j[0] for j in plan(["asr", "barge_in"], "scripted", 1).jobs()] == ["barge_in"]


def test_cli_eval_then_report_side_by_side(tmp_path, capsys):
    from sa_moe.cli import main

    a, b = tmp_path / "noop", tmp_path / "scripted"
    for policy, out in (("noop", a), ("scripted", b)):
        rc = main(["eval", "experiment=ellsa", "eval.tasks=[speech_manipulation]", "episodes=2",
                   f"eval.policy={policy}", "eval.workers=1", "eval.progress=false", "eval.plots=false",
                   "eval.params={speech_manipulation: {suites: [spatial]}}", f"out={out}"])  # fmt: skip
        assert rc == 0, capsys.readouterr().err
    for out in (a, b):
        assert (
            json.loads((out / "metrics.json").read_text())["metrics"]["eval/crashed"]["value"] == 0
        )
    assert main(["report", str(a), str(b), f"out={tmp_path / 'cmp'}"]) == 0
    md = (tmp_path / "cmp" / "report.md").read_text()
    assert "| noop |" in md and "| scripted |" in md
    assert "Δ +100.0 pp" in md  # 2 of 2 vs 0 of 2 on the same seeds
    rows = (tmp_path / "cmp" / "report.csv").read_text().splitlines()
    assert rows[0].startswith("run,label,metric,kind,value") and len(rows) > 4
    assert (tmp_path / "cmp" / "report.png").stat().st_size > 1000
    assert main(["report", str(tmp_path / "nothing")]) == 1
    assert "no such file or directory" in capsys.readouterr().err


@pytest.mark.slow
def test_every_task_kind_with_the_untrained_model(tmp_path, ellsa_cfg):
    tasks = ["asr", "spoken_qa", "speech_manipulation", "speaking_while_acting", "context_vqa",
             "defective_instruction", "barge_in"]  # fmt: skip
    res = run(plan(tasks, "model", 1, settings={"max_seconds": 3.0}), tmp_path / "t", cfg=ellsa_cfg)
    assert not [e.error for e in res.episodes if e.error]
    check_metrics_file(res.paths["metrics"])
    cfg = ellsa_cfg.copy()
    res = run(plan(["calvin_chain"], "model", 1, env="playtable", settings={"max_seconds": 3.0}),
              tmp_path / "c", cfg=cfg)  # fmt: skip
    assert res.episodes[0].error is None and res.episodes[0].chain_completed == 0


@pytest.mark.slow
def test_spawned_workers_give_the_same_records(tmp_path):
    p = plan(["speech_manipulation", "asr"], "random", 2, params=SPATIAL)
    one = D.evaluate(p, tmp_path / "one", workers=1, progress=False)
    two = D.evaluate(p, tmp_path / "two", workers=2, progress=False)

    def strip(e):
        d = e.to_json()
        d.pop("wall_s")
        return d

    assert [strip(e) for e in one.episodes] == [strip(e) for e in two.episodes]
    assert one.metrics == two.metrics


def test_report_marks_equal_runs_not_significant_and_na(tmp_path):
    import shutil

    from sa_moe.eval.report import write_comparison

    a = tmp_path / "a"
    run(plan(["asr", "speech_manipulation"], "noop", 2, params=SPATIAL), a)
    shutil.copytree(a, tmp_path / "b")
    scripted = tmp_path / "s"
    run(plan(["asr", "speech_manipulation"], "scripted", 2, params=SPATIAL), scripted)
    paths = write_comparison([a, tmp_path / "b", scripted], tmp_path / "cmp")
    md = paths["report"].read_text()
    table = md.split("### Robot manipulation")[1].split("###")[0]
    rows = {ln.split(" | ")[0]: ln for ln in table.splitlines() if ln.startswith("| ")}
    assert "Δ +0.0 pp n.s." in rows["| noop (b)"]  # the same episodes: no difference
    assert (
        "Δ +100.0 pp" in rows["| scripted (s)"]
        and "n.s." not in rows["| scripted (s)"].split("Average")[-1]
    )
    speech = md.split("### Speech interaction")[1].split("###")[0]
    assert "| scripted (s) | n/a |" in speech  # the scripted demonstrator is not scored on ASR
    assert "| noop (a) | 100.0% [100.0-100.0] n=2 |" in speech  # says nothing: WER 100%
    assert "n/a" in (a / "report.md").read_text()  # cost does not apply to a baseline
