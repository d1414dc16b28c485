"""Registry[T]: duplicates, lazy targets, did-you-mean, listing what is available."""

from __future__ import annotations

import collections
import sys

import pytest

from sa_moe.registry import (
    DuplicatePluginError,
    InvalidRegistrationError,
    PluginLoadError,
    Registry,
    UnknownPluginError,
)


def test_register_and_get_object_and_lazy_target() -> None:
    reg: Registry[type] = Registry("env")
    reg.register("counter", collections.Counter, source="pkg-a")
    reg.register("ordered", "collections:OrderedDict", source="pkg-a", description="d")
    assert reg.names() == ["counter", "ordered"]
    assert reg.get("counter") is collections.Counter
    entry = reg.entry("ordered")
    assert entry.lazy and entry.meta == {"description": "d"}
    assert reg.get("ordered") is collections.OrderedDict
    assert not entry.lazy
    assert entry.target_name == "collections:OrderedDict"
    assert reg.entry("counter").target_name == "collections:Counter"
    assert "ordered" in reg and "nope" not in reg and len(reg) == 2


def test_lazy_target_is_imported_only_on_lookup(tmp_path, monkeypatch) -> None:
    (tmp_path / "lazy_mod_probe.py").write_text(
        "IMPORTS = []\nIMPORTS.append(1)\nclass Thing: ...\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    reg: Registry[type] = Registry("encoder")
    reg.register("thing", "lazy_mod_probe:Thing", source="probe")
    assert "lazy_mod_probe" not in sys.modules  # registering and listing import nothing
    assert reg.names() == ["thing"]
    assert "lazy_mod_probe" not in sys.modules
    cls = reg.get("thing")
    assert cls.__name__ == "Thing" and sys.modules["lazy_mod_probe"].IMPORTS == [1]
    assert reg.get("thing") is cls
    del sys.modules["lazy_mod_probe"]


def test_duplicate_names_error_naming_both_sources() -> None:
    reg: Registry[object] = Registry("expert")
    reg.register("speech", "collections:Counter", source="sa-moe (sa_moe.experts.plugin)")
    with pytest.raises(DuplicatePluginError) as info:
        reg.register("speech", "collections:OrderedDict", source="acme-experts (acme)")
    msg = str(info.value)
    assert "expert 'speech' is registered twice" in msg
    assert "sa-moe (sa_moe.experts.plugin)" in msg and "acme-experts (acme)" in msg
    assert reg.get("speech") is collections.Counter  # the first registration is untouched


def test_unknown_name_did_you_mean_and_lists_available() -> None:
    reg: Registry[object] = Registry("env")
    for name in ("tabletop", "playtable", "calvin_real"):
        reg.register(name, dict, source="s")
    with pytest.raises(UnknownPluginError) as info:
        reg.get("tabeltop")
    msg = str(info.value)
    assert msg == (
        "unknown env 'tabeltop'; did you mean 'tabletop'? "
        "available: calvin_real, playtable, tabletop"
    )
    assert isinstance(info.value, LookupError)
    with pytest.raises(UnknownPluginError, match=r"available: calvin_real, playtable, tabletop$"):
        reg.get("zzz")  # nothing close: no suggestion, still the list
    empty: Registry[object] = Registry("task")
    with pytest.raises(UnknownPluginError, match=r"available: \(none registered\)"):
        empty.get("asr")


def test_broken_lazy_target_names_kind_name_package_and_exception() -> None:
    reg: Registry[object] = Registry("tokenizer")
    reg.register("vq", "no_such_module_xyz.sub:VQ", source="acme (acme.plugin)", package="acme")
    reg.register("ok", "collections:Counter", source="acme (acme.plugin)", package="acme")
    with pytest.raises(PluginLoadError) as info:
        reg.get("vq")
    msg = str(info.value)
    assert "tokenizer 'vq'" in msg and "'no_such_module_xyz.sub:VQ'" in msg
    assert "ModuleNotFoundError" in msg and "package 'acme'" in msg
    assert reg.get("ok") is collections.Counter
    reg.register("attr", "collections:NoSuchAttr", source="acme", package="acme")
    with pytest.raises(PluginLoadError, match="AttributeError"):
        reg.get("attr")


@pytest.mark.parametrize(
    ("name", "target", "match"),
    [
        ("", dict, "names are non-empty"),
        ("has space", dict, "names are non-empty"),
        (3, dict, "names are non-empty"),
        ("x", "collections.Counter", "'package.module:attribute'"),
        ("x", "collections:", "'package.module:attribute'"),
        ("x", None, "target None"),
    ],
)
def test_invalid_registrations(name, target, match) -> None:
    with pytest.raises(InvalidRegistrationError, match=match):
        Registry("env").register(name, target, source="bad-plugin")
