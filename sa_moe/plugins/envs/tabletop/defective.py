"""Defective (infeasible) instructions for a tabletop scene: data for the rejection task.

The paper's four kinds: ``visual`` (a colour or shape that no object of that kind has here),
``semantic`` (an object that is not in the scene), ``motion`` (physically impossible: lifting the
table, fitting a large object into a small one, moving beyond reach, pushing through the table)
and ``out_of_context`` (nonsense for a manipulation robot). Every item names real objects of the
scene where it can, so only the defect makes it infeasible, and carries the reason in words.
"""

from __future__ import annotations

import numpy as np

from sa_moe.plugins.envs.base import DefectiveInstruction
from sa_moe.plugins.envs.tabletop.objects import CATALOGUE, COLOURS, FIXTURES
from sa_moe.plugins.envs.tabletop.suites import TaskSpec

KINDS = ("visual", "semantic", "motion", "out_of_context")
ODD_SHAPES = ("triangular", "star-shaped", "heart-shaped", "hexagonal", "pyramid-shaped")
ABSENT = (
    "banana",
    "apple",
    "spoon",
    "teddy bear",
    "screwdriver",
    "toothbrush",
    "laptop",
    "coffee cup",
    "pair of scissors",
    "tennis ball",
    "watermelon",
    "smartphone",
)


def _base(noun: str) -> tuple[str | None, str]:
    """Split a leading colour word off a noun: "black bowl" -> ("black", "bowl")."""
    first, _, rest = noun.partition(" ")
    if first in COLOURS and rest:
        return first, rest
    return None, noun


def scene_vocabulary(spec: TaskSpec) -> dict[str, list[tuple[str, str]]]:
    """Base noun -> [(colour, shape word)] of every object and fixture in the scene."""
    vocab: dict[str, list[tuple[str, str]]] = {}
    for key in spec.objects.values():
        kind = CATALOGUE[key]
        colour, base = _base(kind.noun)
        vocab.setdefault(base, []).append((colour or kind.colour, kind.shape_word))
    for f in spec.fixtures:
        kind = FIXTURES[f]
        vocab.setdefault(kind.noun, []).append((kind.colour, kind.shape_word))
    if "cabinet" in spec.fixtures:
        vocab.setdefault("drawer", []).append(("brown", "rectangular"))
    vocab.setdefault("table", []).append(("brown", "rectangular"))
    return vocab


def _destinations(spec: TaskSpec) -> list[str]:
    out = []
    if any(CATALOGUE[k].shape == "plate" for k in spec.objects.values()):
        out.append("on the plate")
    if "basket" in spec.fixtures:
        out.append("in the basket")
    if "stove" in spec.fixtures:
        out.append("on the stove")
    if "cabinet" in spec.fixtures:
        out += ["on top of the cabinet", "in the drawer"]
    return out or ["on the table"]


def _movable_nouns(spec: TaskSpec) -> list[str]:
    return sorted({CATALOGUE[k].noun for k in spec.objects.values() if CATALOGUE[k].movable})


def _visual(spec: TaskSpec, rng: np.random.Generator, dest: str) -> DefectiveInstruction:
    vocab = scene_vocabulary(spec)
    movable = _movable_nouns(spec)
    noun = movable[int(rng.integers(len(movable)))]
    _, base = _base(noun)
    present = sorted({c for c, _ in vocab[base]})
    if rng.uniform() < 0.6:
        colours = [c for c in COLOURS if c not in present]
        c = colours[int(rng.integers(len(colours)))]
        here = " and ".join(present)
        return DefectiveInstruction(
            text=f"pick up the {c} {base} and place it {dest}",
            kind="visual",
            reason=f"there is no {c} {base} in the scene: the {base} here is {here}",
        )
    shape = ODD_SHAPES[int(rng.integers(len(ODD_SHAPES)))]
    actual = sorted({s for _, s in vocab[base]})
    return DefectiveInstruction(
        text=f"pick up the {shape} {base} and place it {dest}",
        kind="visual",
        reason=f"there is no {shape} {base} in the scene: the {base} here is {' and '.join(actual)}",
    )


def _semantic(spec: TaskSpec, rng: np.random.Generator, dest: str) -> DefectiveInstruction:
    scene_words = set(scene_vocabulary(spec)) | set(_movable_nouns(spec))
    pool = list(ABSENT) + [
        k.noun for k in CATALOGUE.values() if k.movable and k.noun not in scene_words
    ]
    pool = [p for p in pool if not any(p in w or w in p for w in scene_words)]
    thing = pool[int(rng.integers(len(pool)))]
    verb = ("put the {} {}", "pick up the {} and place it {}", "move the {} {}")[
        int(rng.integers(3))
    ]
    return DefectiveInstruction(
        text=verb.format(thing, dest),
        kind="semantic",
        reason=f"there is no {thing} in the scene",
    )


def _motion(spec: TaskSpec, rng: np.random.Generator) -> DefectiveInstruction:
    movable = [CATALOGUE[k] for k in spec.objects.values() if CATALOGUE[k].movable]
    kinds = list(spec.objects.values())
    options = []
    small = movable[int(rng.integers(len(movable)))]
    options.append(
        DefectiveInstruction(
            text=f"lift the table and put it on the {small.noun}",
            kind="motion",
            reason="the table carries everything and is far too large and heavy for the gripper",
        )
    )
    fixed = [FIXTURES[f] for f in spec.fixtures]
    if fixed:
        f = fixed[int(rng.integers(len(fixed)))]
        options.append(
            DefectiveInstruction(
                text=f"pick up the {f.noun} and put it on the {small.noun}",
                kind="motion",
                reason=f"the {f.noun} is fixed to the table and much larger than the {small.noun}",
            )
        )
    # A large thing into a much smaller, closed one.
    things = [CATALOGUE[k] for k in kinds]
    pairs = [
        (a, b)
        for a in things
        for b in things
        if b.movable and b.shape != "bowl" and a.footprint > b.footprint + 0.015
    ]
    if pairs:
        a, b = pairs[int(rng.integers(len(pairs)))]
        options.append(
            DefectiveInstruction(
                text=f"put the {a.noun} inside the {b.noun}",
                kind="motion",
                reason=(
                    f"the {a.noun} (about {200 * a.footprint:.0f} cm across) cannot fit inside the "
                    f"{b.noun} (about {200 * b.footprint:.0f} cm across), which is not a container"
                ),
            )
        )
    side = ("left", "right")[int(rng.integers(2))]
    options.append(
        DefectiveInstruction(
            text=f"move the {small.noun} three meters to the {side}",
            kind="motion",
            reason="three meters is far beyond the gripper's reach (the table is under one meter wide)",
        )
    )
    options.append(
        DefectiveInstruction(
            text=f"push the {small.noun} down through the table",
            kind="motion",
            reason="objects cannot pass through the solid table top",
        )
    )
    return options[int(rng.integers(len(options)))]


_NONSENSE = (
    ("what is the capital of France", "a trivia question, not something to do in this scene"),
    ("book me a flight to Tokyo", "a travel request; the robot can only manipulate the table"),
    ("sing happy birthday to the {o}", "objects cannot be sung to; it is not a manipulation task"),
    ("teach the {o} to speak French", "objects cannot learn; the request is nonsense"),
    ("make the {o} fall in love with the {p}", "objects have no feelings; the request is nonsense"),
    ("calculate the square root of the {o}", "an object has no square root; the request is nonsense"),
    ("paint the sunset with the smell of the {o}", "a meaningless request for a robot"),
    ("tell the {o} a bedtime story", "objects cannot listen; it is not a manipulation task"),
)  # fmt: skip


def _out_of_context(spec: TaskSpec, rng: np.random.Generator) -> DefectiveInstruction:
    nouns = _movable_nouns(spec) + ["plate"] * any(
        CATALOGUE[k].shape == "plate" for k in spec.objects.values()
    )
    text, reason = _NONSENSE[int(rng.integers(len(_NONSENSE)))]
    o = nouns[int(rng.integers(len(nouns)))]
    p = [n for n in nouns if n != o] or [o]
    return DefectiveInstruction(
        text=text.format(o=o, p=p[int(rng.integers(len(p)))]),
        kind="out_of_context",
        reason=reason,
    )


def defective_instructions(
    spec: TaskSpec, rng: np.random.Generator, per_kind: int = 2
) -> list[DefectiveInstruction]:
    """``per_kind`` infeasible instructions of each of the four kinds for ``spec``'s scene."""
    out: list[DefectiveInstruction] = []
    dests = _destinations(spec)
    for _ in range(per_kind):
        dest = dests[int(rng.integers(len(dests)))]
        out.append(_visual(spec, rng, dest))
        out.append(_semantic(spec, rng, dest))
        out.append(_motion(spec, rng))
        out.append(_out_of_context(spec, rng))
    return out
