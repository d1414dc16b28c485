"""Plugin loading: built-ins, entry points of fake installed distributions, broken plugins."""

from __future__ import annotations

import sys

import pytest

from sa_moe.registry import (
    BUILTIN_PLUGINS,
    DuplicatePluginError,
    PluginError,
    PluginManager,
    UnknownPluginError,
    available,
    get_plugin_manager,
    hookimpl,
    lookup,
)
from sa_moe.registry.errors import PluginLoadError

GOOD = """
from sa_moe.registry import hookimpl
from sa_moe.registry.errors import PluginLoadError
LOADS = []
LOADS.append(1)

class Gripper:
    pass

@hookimpl
def sa_moe_register_envs(register):
    register("acme_arm", "acme_good.envs:Arm", description="an arm")
    register("acme_gripper", Gripper)

@hookimpl
def sa_moe_register_tasks(register):
    register("acme_pick", "acme_good.envs:Arm")
"""
GOOD_ENVS = """
class Arm:
    def __init__(self, speed=1.0):
        self.speed = speed
"""
BROKEN = """
import acme_dependency_that_is_not_installed  # noqa
"""


def test_entry_point_plugin_is_discovered_with_its_package(fake_dist) -> None:
    fake_dist(
        "acme-good",
        {"acme_good.__init__": "", "acme_good.plugin": GOOD, "acme_good.envs": GOOD_ENVS},
        {"acme": "acme_good.plugin"},
    )
    pm = get_plugin_manager()
    assert "acme_arm" in available("env") and "acme_gripper" in available("env")
    assert available("task") == [n for n in available("task")] and "acme_pick" in available("task")
    assert "acme_good.envs" not in sys.modules  # lazy: not imported by listing
    arm = lookup("env", "acme_arm")(speed=2.0)
    assert arm.speed == 2.0 and type(arm).__module__ == "acme_good.envs"
    entry = pm.entry("env", "acme_arm")
    assert entry.package == "acme-good" and entry.meta == {"description": "an arm"}
    assert entry.source == "acme-good (acme-good:acme)"
    info = [p for p in pm.plugins if p.package == "acme-good"]
    assert len(info) == 1 and info[0].origin == "entry point acme = acme_good.plugin"


def test_manager_is_created_once_and_cached(fake_dist) -> None:
    fake_dist(
        "acme-good",
        {"acme_good.__init__": "", "acme_good.plugin": GOOD, "acme_good.envs": GOOD_ENVS},
        {"acme": "acme_good.plugin"},
    )
    pm = get_plugin_manager()
    assert get_plugin_manager() is pm
    available("env"), available("task"), lookup("env", "acme_gripper")
    assert sys.modules["acme_good.plugin"].LOADS == [1]  # the plugin module ran once
    assert pm.registries is pm.registries  # registries built once


def test_autoload_disabled_by_env_var_and_argument(fake_dist, monkeypatch) -> None:
    fake_dist(
        "acme-good",
        {"acme_good.__init__": "", "acme_good.plugin": GOOD, "acme_good.envs": GOOD_ENVS},
        {"acme": "acme_good.plugin"},
    )
    monkeypatch.setenv("SA_MOE_DISABLE_PLUGIN_AUTOLOAD", "1")
    assert "acme_arm" not in available("env")
    assert all(p.origin == "built-in" for p in get_plugin_manager().plugins)
    assert "acme_arm" in get_plugin_manager(autoload_entry_points=True).available("env")
    monkeypatch.setenv("SA_MOE_DISABLE_PLUGIN_AUTOLOAD", "0")
    assert "acme_arm" in get_plugin_manager().available("env")
    assert "acme_arm" not in PluginManager(autoload_entry_points=False).available("env")


def test_broken_plugin_is_reported_and_the_others_keep_working(fake_dist) -> None:
    fake_dist(
        "acme-good",
        {"acme_good.__init__": "", "acme_good.plugin": GOOD, "acme_good.envs": GOOD_ENVS},
        {"acme": "acme_good.plugin"},
    )
    fake_dist(
        "acme-broken",
        {"acme_broken.__init__": "", "acme_broken.plugin": BROKEN},
        {"broken": "acme_broken.plugin"},
    )
    pm = get_plugin_manager()
    problems = [p for p in pm.problems if p.package == "acme-broken"]
    assert len(problems) == 1
    assert problems[0].stage == "import"
    assert (
        problems[0].error
        == "ModuleNotFoundError: No module named 'acme_dependency_that_is_not_installed'"
    )
    assert str(problems[0]).startswith("plugin 'acme-broken:broken' from package 'acme-broken'")
    assert lookup("env", "acme_arm").__name__ == "Arm"  # the good plugin still works
    with pytest.raises(UnknownPluginError) as info:
        lookup("env", "acme_broken_env")
    assert "acme-broken" in str(info.value) and "acme_dependency_that_is_not_installed" in str(
        info.value
    )


def test_plugin_whose_hook_raises_is_isolated() -> None:
    class Half:
        @hookimpl
        def sa_moe_register_envs(self, register):
            register("half_a", dict)
            raise RuntimeError("config file missing")

    class Fine:
        @hookimpl
        def sa_moe_register_envs(self, register):
            register("fine", dict)

    pm = PluginManager(builtins=(), autoload_entry_points=False)
    pm.register_plugin(Half(), "half", package="half-pkg")
    pm.register_plugin(Fine(), "fine")
    assert pm.available("env") == ["fine"]  # nothing of the failing hook call is kept
    (problem,) = pm.problems
    assert (problem.plugin, problem.package, problem.stage) == (
        "half",
        "half-pkg",
        "sa_moe_register_envs",
    )
    assert problem.error == "RuntimeError: config file missing"


def test_duplicates_across_plugins_name_both_and_leave_other_names_working() -> None:
    class A:
        @hookimpl
        def sa_moe_register_experts(self, register):
            register("speech", "collections:Counter")
            register("only_a", dict)

    class B:
        @hookimpl
        def sa_moe_register_experts(self, register):
            register("speech", "collections:OrderedDict")

    pm = PluginManager(builtins=(), autoload_entry_points=False)
    pm.register_plugin(A(), "a", package="pkg-a")
    pm.register_plugin(B(), "b", package="pkg-b")
    with pytest.raises(DuplicatePluginError) as info:
        pm.lookup("expert", "speech")
    assert str(info.value).startswith(
        "expert 'speech' is registered twice: first by pkg-a (a), then by pkg-b (b)"
    )
    assert pm.lookup("expert", "only_a") is dict
    assert [p.stage for p in pm.problems] == ["conflict"]
    assert "speech" not in pm.registry("expert")


def test_a_built_in_wins_a_clash_and_the_third_party_gets_the_error() -> None:
    from sa_moe.plugins.envs.tabletop import TabletopEnv

    class Clash:
        @hookimpl
        def sa_moe_register_envs(self, register):
            register("tabletop", dict)

    pm = PluginManager(autoload_entry_points=False)
    pm.register_plugin(Clash(), "clash", package="acme-sim")
    assert pm.lookup("env", "tabletop") is TabletopEnv
    [problem] = pm.problems
    assert problem.package == "acme-sim" and problem.stage == "conflict"
    assert "which sa-moe provides built in; the built-in is kept" in str(problem)


def test_register_and_unregister_at_runtime_rebuilds_registries() -> None:
    class P:
        @hookimpl
        def sa_moe_register_encoders(self, register):
            register("probe_enc", dict)

    pm = PluginManager(builtins=(), autoload_entry_points=False)
    assert pm.available("encoder") == []
    pm.register_plugin(P(), "probe")
    assert pm.available("encoder") == ["probe_enc"]
    with pytest.raises(PluginError, match="already registered"):
        pm.register_plugin(P(), "probe")
    pm.unregister_plugin("probe")
    assert pm.available("encoder") == []


def test_misspelled_hook_is_reported_with_suggestion() -> None:
    class Typo:
        @hookimpl
        def sa_moe_register_env(self, register):  # missing "s"
            register("x", dict)

    pm = PluginManager(builtins=(), autoload_entry_points=False)
    with pytest.raises(PluginError) as info:
        pm.register_plugin(Typo(), "typo")
    assert "unknown hook 'sa_moe_register_env', did you mean 'sa_moe_register_envs'" in str(
        info.value
    )


def test_unknown_kind_did_you_mean_and_plural_aliases() -> None:
    pm = PluginManager(builtins=(), autoload_entry_points=False)
    with pytest.raises(UnknownPluginError, match=r"unknown plugin kind 'evn'; did you mean 'env'"):
        pm.available("evn")
    assert pm.registry("envs") is pm.registry("env")
    assert pm.registry("modalities") is pm.registry("modality")


def test_a_missing_builtin_is_an_error_a_broken_one_is_reported(tmp_path, monkeypatch) -> None:
    (tmp_path / "probe_builtin_broken.py").write_text("raise ValueError('bad constant')\n")
    (tmp_path / "probe_builtin_ok.py").write_text(
        "from sa_moe.registry import hookimpl\n"
        "@hookimpl\ndef sa_moe_register_tasks(register):\n    register('probe_task', dict)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    pm = PluginManager(
        builtins=("probe_builtin_broken", "probe_builtin_ok"), autoload_entry_points=False
    )
    assert pm.available("task") == ["probe_task"]
    assert [(p.plugin, p.package, p.error) for p in pm.problems] == [
        ("probe_builtin_broken", "sa-moe", "ValueError: bad constant")
    ]
    for missing in ("probe_builtin_missing", "sa_moe.no_such_pkg.plugin"):
        pm = PluginManager(builtins=(missing, "probe_builtin_ok"), autoload_entry_points=False)
        with pytest.raises(
            PluginLoadError, match=f"built-in plugin module '{missing}' does not exist"
        ):
            pm.available("task")
    for m in ("probe_builtin_broken", "probe_builtin_ok"):
        sys.modules.pop(m, None)


def test_first_party_builtins_load_without_problems() -> None:
    pm = PluginManager(autoload_entry_points=False)
    assert pm.problems == []
    loaded = {p.name for p in pm.plugins}
    assert loaded == set(BUILTIN_PLUGINS)  # every built-in module loads; none is skipped
    assert all(p.package == "sa-moe" for p in pm.plugins)
