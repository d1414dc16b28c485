"""Fixtures: fake installed distributions (real ``importlib.metadata`` discovery, temp dir)."""

from __future__ import annotations

import sys
import textwrap
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from sa_moe.registry import reset_plugin_manager


@pytest.fixture
def fake_dist(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Callable[..., Path]]:
    """Install a fake distribution on sys.path: ``fake_dist(name, modules={...}, entry_points={})``.

    It writes ``<name>-0.1.dist-info`` (METADATA + entry_points.txt of group ``sa_moe``) and the
    given modules into one temp dir that is prepended to sys.path, so
    ``importlib.metadata.entry_points(group="sa_moe")`` finds it exactly as it finds a
    pip-installed package. Modules imported from there are removed from sys.modules afterwards.
    """
    site = tmp_path / "site"
    site.mkdir()
    monkeypatch.syspath_prepend(str(site))
    written: list[str] = []

    def make(
        name: str,
        modules: dict[str, str],
        entry_points: dict[str, str],
        extra_path: Path | None = None,
    ) -> Path:
        for mod, source in modules.items():
            path = site / (mod.replace(".", "/") + ".py")
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(textwrap.dedent(source))
            written.append(mod.split(".")[0])
        info = site / f"{name.replace('-', '_')}-0.1.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
        eps = "".join(f"{k} = {v}\n" for k, v in entry_points.items())
        (info / "entry_points.txt").write_text(f"[sa_moe]\n{eps}")
        if extra_path is not None:  # the distribution's code lives elsewhere (a src/ layout)
            monkeypatch.syspath_prepend(str(extra_path))
            written.extend(p.name for p in extra_path.iterdir() if p.is_dir())
        reset_plugin_manager()
        return site

    yield make
    for top in written:
        for key in [k for k in sys.modules if k == top or k.startswith(top + ".")]:
            del sys.modules[key]
    reset_plugin_manager()


@pytest.fixture(autouse=True)
def _fresh_manager(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    monkeypatch.delenv("SA_MOE_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    reset_plugin_manager()
    yield
    reset_plugin_manager()
