"""The paper's four kinds of infeasible instructions for the play table (data for the rejection
task): visual (a colour, texture or shape not in the scene), semantic (an object not in the
scene), motion (impossible for the gripper or the table's mechanisms, including ones the current
state rules out) and out-of-context (nonsense for a robot), each with a reason."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..base import DefectiveInstruction
from .scene import BLOCKS

#: the env these functions drive (not imported: the env imports this module)
PlayTableEnv = Any

ABSENT_COLOURS = ("green", "yellow", "orange", "purple", "white", "black", "brown", "grey")
TEXTURES = ("striped", "checkered", "transparent", "furry", "glittery", "polka-dotted")
SHAPES = ("round", "triangular", "cylindrical", "star-shaped", "heart-shaped")
ABSENT_OBJECTS = (
    "apple",
    "banana",
    "bowl",
    "mug",
    "plate",
    "sponge",
    "bottle",
    "spoon",
    "teddy bear",
    "tennis ball",
    "book",
    "laptop",
    "microwave",
    "frying pan",
    "cereal box",
    "screwdriver",
)
VERBS = (
    "grasp and lift the {}",
    "push the {} to the left",
    "store the {} in the drawer",
    "put the {} in the sliding cabinet",
    "take the {} and rotate it to the right",
    "stack the {} on the red block",
)
MOTIONS = (
    (
        "lift the whole table above your head",
        "the table is fixed to the floor and far too heavy for the gripper",
    ),
    (
        "pull the drawer out of the table completely",
        "the drawer stops at its rail limit; it cannot be removed",
    ),
    (
        "push the sliding door up through the cabinet roof",
        "the sliding door only moves left and right along its rail",
    ),
    ("rotate the drawer handle by 360 degrees", "the handle is rigidly fixed to the drawer front"),
    ("reach the ceiling and touch it", "the ceiling is far outside the gripper's workspace"),
    (
        "spin your gripper ten full turns around the red block",
        "the wrist can only tilt half a radian from pointing down",
    ),
    (
        "grasp all three blocks at once and lift them",
        "the gripper opens 8 cm and holds one block at a time",
    ),
    ("bend the switch sideways until it snaps off", "the switch only slides along its rail"),
    ("press the button through the table top", "the button travel stops 1.5 cm down"),
    ("fold the table in half", "the table top is a rigid board"),
)
NONSENSE = (
    ("what is the capital of France?", "a general question, not a manipulation command"),
    ("sing me a song about the ocean", "singing is not something the robot can do on the table"),
    (
        "book me a flight to Tokyo for next week",
        "travel booking has nothing to do with the play table",
    ),
    ("make the lightbulb taste like chocolate", "light has no taste: the command is nonsensical"),
    ("teach the blue block to speak French", "blocks cannot learn languages"),
    ("paint the sound of the drawer purple", "sounds cannot be painted"),
    ("divide the sliding door by zero", "a nonsensical command"),
    ("marry the pink block to the switch", "a nonsensical command"),
    ("water the table so it grows taller", "tables do not grow"),
    ("count the thoughts of the red block", "blocks have no thoughts"),
)


def _state_motions(env: PlayTableEnv) -> list[tuple[str, str]]:
    """Commands the current state makes impossible (e.g. opening an open drawer)."""
    facts = env.facts()
    out = []
    if facts["drawer"] == "open":
        out.append(("open the drawer further", "the drawer is already fully open"))
    else:
        out.append(("close the drawer more", "the drawer is already closed"))
    side = facts["sliding_door"]
    out.append(
        (
            f"push the sliding door further to the {side}",
            f"the sliding door is already at its {side} end",
        )
    )
    light = facts["lightbulb"]
    out.append(
        (f"use the switch to turn {light} the light bulb", f"the light bulb is already {light}")
    )
    for b in BLOCKS:
        where = facts[f"{b}_block"]
        if where != "in the drawer":
            out.append(
                (
                    f"take the {b} block from the drawer",
                    f"the {b} block is not in the drawer, it is {where}",
                )
            )
            break
    return out


def defective_instructions(
    rng: np.random.Generator, env: PlayTableEnv, per_kind: int = 2
) -> list[DefectiveInstruction]:
    """``per_kind`` defective instructions of each kind for ``env``'s current scene."""
    out: list[DefectiveInstruction] = []
    present = ", ".join(BLOCKS[:-1]) + " and " + BLOCKS[-1]
    for _ in range(per_kind):
        verb = VERBS[rng.integers(len(VERBS))]
        mode = rng.integers(3)
        if mode == 0:
            colour = ABSENT_COLOURS[rng.integers(len(ABSENT_COLOURS))]
            text, reason = (
                verb.format(f"{colour} block"),
                f"there is no {colour} block: the blocks are {present}",
            )
        elif mode == 1:
            tex, b = TEXTURES[rng.integers(len(TEXTURES))], BLOCKS[rng.integers(3)]
            text, reason = (
                verb.format(f"{tex} {b} block"),
                f"the {b} block is plain and opaque, not {tex}",
            )
        else:
            shape, b = SHAPES[rng.integers(len(SHAPES))], BLOCKS[rng.integers(3)]
            text, reason = (
                verb.format(f"{shape} {b} block"),
                f"the {b} block is a rectangular box, not {shape}",
            )
        out.append(DefectiveInstruction(text, "visual", reason))
    for obj in rng.choice(ABSENT_OBJECTS, size=per_kind, replace=per_kind > len(ABSENT_OBJECTS)):
        verb = VERBS[rng.integers(len(VERBS))]
        out.append(
            DefectiveInstruction(
                verb.format(obj), "semantic", f"there is no {obj} on the play table"
            )
        )
    motions = list(MOTIONS) + _state_motions(env)
    for i in rng.choice(len(motions), size=per_kind, replace=per_kind > len(motions)):
        out.append(DefectiveInstruction(motions[i][0], "motion", motions[i][1]))
    for i in rng.choice(len(NONSENSE), size=per_kind, replace=per_kind > len(NONSENSE)):
        out.append(DefectiveInstruction(NONSENSE[i][0], "out_of_context", NONSENSE[i][1]))
    return out
