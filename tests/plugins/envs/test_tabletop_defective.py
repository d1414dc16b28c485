"""Defective instructions of the tabletop scenes: four kinds, each with a reason, none feasible."""

from __future__ import annotations

import re

import numpy as np
import pytest

from sa_moe.plugins.envs.base import DefectiveInstruction
from sa_moe.plugins.envs.tabletop import SUITES, TASKS, TabletopEnv
from sa_moe.plugins.envs.tabletop.defective import (
    ABSENT,
    KINDS,
    ODD_SHAPES,
    defective_instructions,
    scene_vocabulary,
)
from sa_moe.plugins.envs.tabletop.objects import CATALOGUE, COLOURS, FIXTURES

SPECS = [t for s in SUITES for t in TASKS[s]]


def _scene_nouns(spec):
    return {CATALOGUE[k].noun for k in spec.objects.values()} | {
        FIXTURES[f].noun for f in spec.fixtures
    }


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: f"{s.suite}-{s.index}")
def test_four_kinds_with_reasons_none_feasible(spec):
    items = defective_instructions(spec, np.random.default_rng(spec.index), per_kind=3)
    assert len(items) == 12
    assert all(isinstance(d, DefectiveInstruction) for d in items)
    assert {d.kind for d in items} == set(KINDS)
    vocab = scene_vocabulary(spec)
    nouns = _scene_nouns(spec)
    for d in items:
        assert d.text and len(d.reason) > 10
        assert d.text not in spec.instructions
        if d.kind == "visual":
            # "the <attribute> <base noun>": the base noun is in the scene, the attribute is not
            m = re.match(r"pick up the (\S+) (.+?) and place it (.+)$", d.text)
            assert m, d.text
            attr, base = m.group(1), m.group(2)
            assert base in vocab, d.text
            colours = {c for c, _ in vocab[base]}
            shapes = {s for _, s in vocab[base]}
            if attr in COLOURS:
                assert attr not in colours, d.text
            else:
                assert attr in ODD_SHAPES and attr not in shapes, d.text
            assert attr in d.reason and base in d.reason
        elif d.kind == "semantic":
            thing = re.search(r"the (.+?) (?:on|in|and)\b", d.text).group(1)
            assert thing not in nouns and not any(thing in n for n in nouns), d.text
            assert thing in ABSENT or thing in {k.noun for k in CATALOGUE.values()}
            assert d.reason == f"there is no {thing} in the scene"
        elif d.kind == "motion":
            if d.text.startswith("lift the table"):
                pass  # the table is never movable
            elif d.text.startswith("pick up the "):
                fixture = re.match(r"pick up the (.+?) and put", d.text).group(1)
                assert fixture in {FIXTURES[f].noun for f in spec.fixtures}
            elif " inside the " in d.text:
                a, b = re.match(r"put the (.+) inside the (.+)$", d.text).groups()
                ka = next(k for k in CATALOGUE.values() if k.noun == a)
                kb = next(k for k in CATALOGUE.values() if k.noun == b)
                assert kb.shape != "bowl" and ka.footprint > kb.footprint
            else:
                assert "three meters" in d.text or "through the table" in d.text, d.text
        else:
            assert not re.match(r"(pick up|put|place|move|open|close|turn)\b", d.text)


def test_same_rng_same_instructions_and_env_method():
    env = TabletopEnv(suite="spatial", task=3, image_size=None)
    a = env.defective_instructions(np.random.default_rng(7))
    b = env.defective_instructions(7)
    assert [(d.text, d.kind, d.reason) for d in a] == [(d.text, d.kind, d.reason) for d in b]
    assert {d.kind for d in a} == set(KINDS)
    # the spatial scene's bowls are black: a visual defect names another colour or a shape
    vis = [d for d in defective_instructions(env.spec, np.random.default_rng(0), 20)
           if d.kind == "visual" and " bowl " in d.text]  # fmt: skip
    assert vis and all("black bowl" not in d.text for d in vis)
    env.close()
