"""The sa-moe command: plugins, describe (single run and multirun), config, errors."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from sa_moe.cli import main
from sa_moe.registry import get_plugin_manager, reset_plugin_manager


@pytest.fixture(autouse=True)
def _no_third_party(monkeypatch):
    monkeypatch.setenv("SA_MOE_DISABLE_PLUGIN_AUTOLOAD", "1")
    monkeypatch.setenv("COLUMNS", "200")
    reset_plugin_manager()
    yield
    reset_plugin_manager()


def _rows(text: str) -> list[list[str]]:
    """Table rows of rich output as lists of cell texts."""
    return [
        [c.strip() for c in line.strip("│ ").split("│")]
        for line in text.splitlines()
        if line.startswith("│")
    ]


def test_plugins_lists_every_registered_name_with_its_package(capsys) -> None:
    code = main(["plugins"])
    out = capsys.readouterr().out
    manager = get_plugin_manager()
    listed = {(r[0], r[1]) for r in _rows(out) if len(r) == 5 and r[0]}
    for kind in ("tokenizer", "encoder"):
        for name in manager.available(kind):
            assert (kind, name) in listed
    assert ("encoder", "mamba_streaming") in listed and ("tokenizer", "fast") in listed
    assert "sa_moe.plugins.speech.plugin" in out
    assert code == 0 and manager.problems == [] and "problem:" not in out


class _Broken:
    from sa_moe.registry import hookimpl

    @hookimpl
    def sa_moe_register_envs(self, register):
        raise RuntimeError("simulator SDK missing")


def test_a_broken_plugin_is_reported_by_every_command(capsys) -> None:
    get_plugin_manager().register_plugin(_Broken(), "broken", package="acme-broken")
    assert main(["plugins"]) == 1
    line = [x for x in capsys.readouterr().out.splitlines() if x.startswith("problem:")]
    assert len(line) == 1 and "acme-broken" in line[0] and "simulator SDK missing" in line[0]
    assert len(line[0]) > 100  # one line, never wrapped at the table width
    assert main(["config", "experiment=ellsa"]) == 0  # still works, and says so once
    err = capsys.readouterr().err
    assert err.count("problem:") == 1 and "acme-broken" in err


def test_plugins_json(capsys) -> None:
    import json

    assert main(["plugins", "--json", "--kind", "modality"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {e["name"] for e in doc["plugins"]["modality"]} >= {"speech", "image", "text", "action"}
    assert set(doc["plugins"]) == {"modality"} and doc["problems"] == []


def test_an_sa_moe_error_is_one_line_and_exit_1_with_debug_for_the_traceback(capsys) -> None:
    assert main(["run", "experiment=ellsa", "run.seconds=abc"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "sa-moe run: RunConfigError: run.seconds='abc' is not a float; pass e.g. run.seconds=20",
        "(the traceback: add --debug)",
    ]
    from sa_moe.commands.run import RunConfigError

    with pytest.raises(RunConfigError):
        main(["run", "experiment=ellsa", "run.seconds=abc", "--debug"])
    assert main(["describe", "experiment=ellsa", "size=paper"]) == 1
    err = capsys.readouterr().err
    assert "BuildError: experiment 'ellsa' at size=paper loads local checkpoints" in err
    assert "Traceback" not in err


def test_plugins_kind_filter(capsys) -> None:
    main(["plugins", "--kind", "encoder"])
    kinds = {r[0] for r in _rows(capsys.readouterr().out) if len(r) == 5 and r[0]}
    assert kinds == {"encoder"}


def test_describe_prints_experts_geometry_and_routing(capsys) -> None:
    assert main(["describe", "experiment=ellsa_sva", "size=tiny"]) == 0
    out = capsys.readouterr().out
    rows = _rows(out)
    experts = [r for r in rows if len(r) == 9 and r[3] in ("llama", "emu3_text_model")]
    assert [(r[0], r[1], r[2], r[4]) for r in experts] == [
        ("0", "speech", "speech_llm", "64"),
        ("1", "vision", "univla_libero", "96"),
        ("2", "action", "univla_libero", "96"),
    ]
    assert experts[0][7] == "llama3 theta=500000" and experts[2][7] == "default theta=1e+06"
    assert [r[3] for r in experts] == ["llama", "emu3_text_model", "emu3_text_model"]
    assert "shared geometry layers=2 heads=4 kv_heads=2 head_dim=16" in out
    params = [int(r[8].replace(",", "")) for r in experts]
    assert params[1] == params[2] and params[0] < params[1]
    routing = {
        r[1]: (r[4], r[5], r[6])
        for r in rows
        if len(r) == 9
        and r[0].isdigit()
        and r[2] in ("prompt", "speech", "image", "text", "action")
    }
    assert routing == {
        "prompt": ("speech", "0", "-"),
        "speech_in": ("speech", "0", "5 embeddings"),
        "image_front": ("vision", "1", "625 tokens"),
        "image_wrist": ("vision", "1", "625 tokens"),
        "text_out": ("speech", "0", "8 tokens"),
        "action_out": ("action", "2", "10 frames"),
    }
    parts = {
        (r[0], r[1]): (r[3], r[4]) for r in rows if len(r) == 5 and r[0] in ("encoder", "modality")
    }
    assert parts[("encoder", "speech")][0] == "MambaStreamingEncoder"
    # the speech adapter: Linear(32 * 5 -> 64) + Linear(64 -> 64), its LLM and encoder not recounted
    assert parts[("encoder", "speech_frontend")] == (
        "SpeechFrontEnd",
        f"{160 * 64 + 64 + 64 * 64 + 64:,}",
    )


def test_describe_multirun_runs_each_experiment(capsys, tmp_path) -> None:
    main(["describe", "-m", "experiment=ellsa,ellsa_sva,ellsa_sta", f"hydra.sweep.dir={tmp_path}"])
    out = capsys.readouterr().out
    assert re.findall(r"experiment (\w+) +size tiny", out) == ["ellsa", "ellsa_sva", "ellsa_sta"]
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_dir()) == ["0", "1", "2"]


def test_config_prints_the_composed_yaml(capsys) -> None:
    main(["config", "experiment=ellsa_block048"])
    out = capsys.readouterr().out
    assert "name: ellsa_block048" in out and "block_seconds: 0.48" in out


def test_unknown_experiment_fails_listing_the_options(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(["describe", "experiment=elsa"])
    assert info.value.code == 1
    err = capsys.readouterr().err
    assert "Could not find 'experiment/elsa'" in err and "ellsa_sva" in err


def test_unknown_command_did_you_mean(capsys) -> None:
    assert main(["describ"]) == 2
    assert "unknown command 'describ'; did you mean 'describe'?" in capsys.readouterr().err


def test_console_script_and_python_m_are_installed_and_run() -> None:
    exe = Path(sys.executable).parent / "sa-moe"
    env = {**os.environ, "SA_MOE_DISABLE_PLUGIN_AUTOLOAD": "1"}
    for cmd in ([str(exe), "--help"], [sys.executable, "-m", "sa_moe", "--help"]):
        res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
        assert res.returncode == 0 and "sa-moe plugins" in res.stdout
