"""The Hydra SearchPathPlugin adds the config directories that plugins return."""

from __future__ import annotations

import pytest
from hydra.core.plugins import Plugins
from hydra.errors import MissingConfigException
from hydra.plugins.search_path_plugin import SearchPathPlugin

from sa_moe.conf import compose
from sa_moe.registry.hydra_searchpath import SaMoeSearchPathPlugin, register_searchpath_plugin

PLUGIN = """
from pathlib import Path
from sa_moe.registry import hookimpl

@hookimpl
def sa_moe_config_searchpath():
    return [str(Path(__file__).parent / "conf")]
"""


def _conf_plugin(fake_dist) -> None:
    site = fake_dist(
        "acme-conf",
        {"acme_conf.__init__": "", "acme_conf.plugin": PLUGIN},
        {"acme": "acme_conf.plugin"},
    )
    conf = site / "acme_conf" / "conf"
    (conf / "expert").mkdir(parents=True)
    (conf / "experiment").mkdir()
    (conf / "expert" / "acme_llm.yaml").write_text("source: speech_llm\ndescription: acme\n")
    (conf / "experiment" / "acme_exp.yaml").write_text(
        "# @package _global_\n"
        "defaults:\n  - /expert@experts.speech: speech_llm\n  - /expert@experts.acme: acme_llm\n"
        "name: acme_exp\nmodel:\n  experts: [speech, acme]\n"
    )


def test_plugin_config_dir_contributes_groups(fake_dist) -> None:
    _conf_plugin(fake_dist)
    cfg = compose(["experiment=acme_exp"])
    assert cfg.name == "acme_exp"
    assert list(cfg.model.experts) == ["speech", "acme"]
    assert cfg.experts.acme.description == "acme"
    # a plugin option for a built-in group, selected from the command line
    cfg = compose(["experiment=ellsa", "expert@experts.action=acme_llm"])
    assert cfg.experts.action.description == "acme"


def test_without_the_plugin_its_experiment_is_missing(monkeypatch) -> None:
    with pytest.raises(MissingConfigException, match="acme_exp"):
        compose(["experiment=acme_exp"])


def test_searchpath_plugin_is_discoverable_by_hydra() -> None:
    register_searchpath_plugin()
    register_searchpath_plugin()  # idempotent
    found = Plugins.instance().discover(SearchPathPlugin)
    assert found.count(SaMoeSearchPathPlugin) == 1


def test_hydra_plugin_scan_finds_the_namespace_module() -> None:
    """Hydra's own scanner (what it runs over the installed ``hydra_plugins`` namespace) finds
    ``hydra_plugins/sa_moe_searchpath`` and our class in it."""
    import sys
    import types
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "hydra_plugins"
    namespace = types.SimpleNamespace(__path__=[str(root)], __name__="hydra_plugins")
    try:
        found, _ = Plugins._scan_all_plugins(modules=[namespace])
    finally:
        sys.modules.pop("hydra_plugins.sa_moe_searchpath", None)
    assert SaMoeSearchPathPlugin in found


def test_missing_config_dir_is_reported_and_other_dirs_still_added(tmp_path) -> None:
    from sa_moe.registry import PluginManager, hookimpl

    good = tmp_path / "good"
    good.mkdir()

    class Bad:
        @hookimpl
        def sa_moe_config_searchpath(self):
            return str(tmp_path / "missing")

    class Good:
        @hookimpl
        def sa_moe_config_searchpath(self):
            return [good, "pkg://somewhere.conf"]

    pm = PluginManager(builtins=(), autoload_entry_points=False)
    pm.register_plugin(Bad(), "bad")
    pm.register_plugin(Good(), "good")
    assert [(e.provider, e.path) for e in pm.config_searchpath()] == [
        ("good", f"file://{good}"),
        ("good", "pkg://somewhere.conf"),
    ]
    (problem,) = pm.problems
    assert (problem.plugin, problem.stage) == ("bad", "sa_moe_config_searchpath")
    assert "is not a directory" in problem.error and "missing" in problem.error
