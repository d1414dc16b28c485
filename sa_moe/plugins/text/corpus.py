"""The text corpus shipped in ``sa_moe/assets/corpus``.

Instructions, spoken QA, barge-in commands, defective instructions with their rejections, VQA
questions and system prompts.

``.txt`` files hold one utterance per line; ``.tsv`` files have a header line and tab-separated
columns. Every column is text except ``id``, ``kind``, ``scene`` and ``split``; list columns hold
several texts: VQA ``options`` joined by `` / ``, QA ``accepted`` answer forms by `` | ``.
"""

from __future__ import annotations

import csv
from pathlib import Path

_NON_TEXT_COLUMNS = {"id", "kind", "scene", "split"}
#: columns that hold several texts, and what joins them
_LIST_SEPARATORS = {"options": " / ", "accepted": " | "}


def corpus_dir() -> Path:
    """Directory of the shipped corpus (inside the installed package)."""
    from sa_moe.assets import CORPUS, assets_root

    return assets_root() / CORPUS


def corpus_files() -> list[Path]:
    """The corpus files, sorted by name (``.txt`` and ``.tsv``)."""
    d = corpus_dir()
    files = sorted(p for p in d.iterdir() if p.suffix in {".txt", ".tsv"})
    if not files:
        raise FileNotFoundError(f"text corpus: no .txt/.tsv files in {d}; is the package complete?")
    return files


def read_table(name: str) -> list[dict[str, str]]:
    """Rows of ``<name>.tsv`` as dicts keyed by the header (e.g. ``read_table("defective")``)."""
    path = corpus_dir() / f"{name}.tsv"
    if not path.is_file():
        names = [p.stem for p in corpus_files() if p.suffix == ".tsv"]
        raise FileNotFoundError(f"text corpus: no table {name!r}; available: {names}")
    with path.open(encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f, delimiter="\t", quoting=csv.QUOTE_NONE))


def read_lines(name: str) -> list[str]:
    """Non-empty lines of ``<name>.txt`` (e.g. ``read_lines("barge_in")``)."""
    path = corpus_dir() / f"{name}.txt"
    if not path.is_file():
        names = [p.stem for p in corpus_files() if p.suffix == ".txt"]
        raise FileNotFoundError(f"text corpus: no list {name!r}; available: {names}")
    return [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]


def corpus_texts() -> list[str]:
    """Every utterance of the corpus, in file order: what the default text tokenizer learns from."""
    texts: list[str] = []
    for path in corpus_files():
        if path.suffix == ".txt":
            texts.extend(read_lines(path.stem))
        else:
            for row in read_table(path.stem):
                for key, value in row.items():
                    if key in _NON_TEXT_COLUMNS or not value:
                        continue
                    sep = _LIST_SEPARATORS.get(key)
                    parts = value.split(sep) if sep else [value]
                    texts.extend(v.strip() for v in parts if v.strip())
    return texts
