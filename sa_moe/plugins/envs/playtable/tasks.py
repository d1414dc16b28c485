"""CALVIN's 34 tasks on the play table: names, instructions, the oracle that compares a start and
a current state snapshot, and the symbolic conditions/effects that make chains feasible.

A state snapshot (``PlayTableEnv.snapshot()``) is a dict laid out as CALVIN's ``get_info()``::

    {"robot": {"uid": int, "contacts": set[(body, link)]},
     "table": {"uid": int, "links": {"base_link": -1, "plank_link": 0, "drawer_link": 1, ...}},
     "blocks": {"red": {"uid", "pos" [3], "orn" [4] (xyzw), "lin_vel" [3], "ang_vel" [3],
                        "contacts": set[(body, link)]}, ...},
     "doors": {"base__slide": float, "base__drawer": float}, "lights": {"lightbulb": 0|1, "led": 0|1}}

The predicates follow ``calvin_env/envs/tasks.py`` (thresholds included) over those snapshots.
"""

from __future__ import annotations

from collections.abc import Callable
from copy import deepcopy
from dataclasses import dataclass
from itertools import product
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from .scene import BLOCKS

Snapshot = dict[str, Any]


# ---------------------------------------------------------------------------------------------
# base predicates (start snapshot, current snapshot) -> bool
def rotate_object(block: str, z_degrees: float, start: Snapshot, end: Snapshot) -> bool:
    """The block turned more than ``z_degrees`` about z (sign = direction), less than 30 deg about
    x/y, moved less than 0.1 m, and rests on something besides the robot."""
    s, e = start["blocks"][block], end["blocks"][block]
    rot = Rotation.from_quat(e["orn"]) * Rotation.from_quat(s["orn"]).inv()
    x, y, z = rot.as_euler("xyz", degrees=True)
    if np.linalg.norm(np.asarray(e["pos"]) - np.asarray(s["pos"])) > 0.1:
        return False
    if not {c[0] for c in e["contacts"]} - {start["robot"]["uid"]}:
        return False
    if abs(x) >= 30 or abs(y) >= 30:
        return False
    return z_degrees < z < 180 if z_degrees > 0 else -180 < z < z_degrees


def push_object(block: str, dx: float, dy: float, start: Snapshot, end: Snapshot) -> bool:
    """The block slid more than dx (or dy) metres while keeping its supporting surfaces."""
    s, e = start["blocks"][block], end["blocks"][block]
    robot = start["robot"]["uid"]
    sc = {c for c in s["contacts"] if c[0] != robot}
    ec = {c for c in e["contacts"] if c[0] != robot}
    if not (sc and ec and sc <= ec):
        return False
    diff = np.asarray(e["pos"]) - np.asarray(s["pos"])
    if dx:
        return bool(diff[0] > dx) if dx > 0 else bool(diff[0] < dx)
    return bool(diff[1] > dy) if dy > 0 else bool(diff[1] < dy)


def lift_object(block: str, dz: float, surface_link: str, start: Snapshot, end: Snapshot) -> bool:
    """The robot alone holds the block, lifted more than dz from where it lay on ``surface_link``."""
    s, e = start["blocks"][block], end["blocks"][block]
    surface = (start["table"]["uid"], start["table"]["links"][surface_link])
    end_bodies = {c[0] for c in e["contacts"]}
    return bool(
        e["pos"][2] - s["pos"][2] > dz
        and start["robot"]["uid"] in end_bodies
        and len(end_bodies) == 1
        and surface in s["contacts"]
    )


def place_object(dest_link: str, start: Snapshot, end: Snapshot) -> bool:
    """The block the robot held alone at the start now rests on ``dest_link``, untouched."""
    robot = start["robot"]["uid"]
    held = {c[0] for c in start["robot"]["contacts"]}
    if len(held) != 1:
        return False
    uid = next(iter(held))
    if uid in {c[0] for c in end["robot"]["contacts"]}:
        return False
    names = [n for n, b in start["blocks"].items() if b["uid"] == uid]
    if len(names) != 1:
        return False
    sc = {c[0] for c in start["blocks"][names[0]]["contacts"]}
    dest = (end["table"]["uid"], end["table"]["links"][dest_link])
    return robot in sc and len(sc) == 1 and dest in end["blocks"][names[0]]["contacts"]


def push_object_into(src_link: str, dest_link: str, start: Snapshot, end: Snapshot) -> bool:
    """Some block moved from lying on ``src_link`` alone to ``dest_link``; the robot touched it
    neither at the start nor now."""
    robot = start["robot"]["uid"]
    src = (start["table"]["uid"], start["table"]["links"][src_link])
    dest = (end["table"]["uid"], end["table"]["links"][dest_link])
    for name in BLOCKS:
        sc, ec = start["blocks"][name]["contacts"], end["blocks"][name]["contacts"]
        if robot not in {c[0] for c in sc | ec} and len(sc) == 1 and src in sc and dest in ec:
            return True
    return False


def move_door_rel(joint: str, threshold: float, start: Snapshot, end: Snapshot) -> bool:
    """The joint moved by more than ``threshold`` (sign = direction)."""
    d = end["doors"][joint] - start["doors"][joint]
    return 0 < threshold < d or 0 > threshold > d


def toggle_light(light: str, before: int, after: int, start: Snapshot, end: Snapshot) -> bool:
    """The light went from ``before`` to ``after``."""
    return start["lights"][light] == before and end["lights"][light] == after


def _block_uids(snap: Snapshot) -> set[int]:
    return {b["uid"] for b in snap["blocks"].values()}


def stack_objects(start: Snapshot, end: Snapshot, max_vel: float = 1.0) -> bool:
    """A block that touched no block now rests on blocks only, nearly at rest."""
    uids = _block_uids(start)
    for name in BLOCKS:
        s, e = start["blocks"][name], end["blocks"][name]
        sc, ec = {c[0] for c in s["contacts"]}, {c[0] for c in e["contacts"]}
        if not (uids & sc) and (uids & ec) and not (ec - uids):
            if np.all(np.abs(e["lin_vel"]) < max_vel) and np.all(np.abs(e["ang_vel"]) < max_vel):
                return True
    return False


def unstack_objects(start: Snapshot, end: Snapshot, max_vel: float = 1.0) -> bool:
    """A block that rested on blocks only touches no block any more."""
    uids = _block_uids(start)
    for name in BLOCKS:
        s, e = start["blocks"][name], end["blocks"][name]
        sc, ec = {c[0] for c in s["contacts"]}, {c[0] for c in e["contacts"]}
        if (uids & sc) and not (sc - uids) and not (uids & ec):
            if np.all(np.abs(s["lin_vel"]) < max_vel) and np.all(np.abs(s["ang_vel"]) < max_vel):
                return True
    return False


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Task:
    """One CALVIN task: its name, its instruction, its category (a chain never repeats one), its
    oracle ``check(start, end)`` and its symbolic variants [(condition, effect), ...]."""

    name: str
    instruction: str
    category: int
    check: Callable[[Snapshot, Snapshot], bool]
    variants: tuple[tuple[dict[str, Any], dict[str, Any]], ...]


def _tasks() -> dict[str, Task]:
    out: dict[str, Task] = {}

    def add(name, instruction, category, fn, variants):
        out[name] = Task(name, instruction, category, fn, tuple(variants))

    def on_table(b):
        return [({f"{b}_block": "table", "grasped": 0}, {f"{b}_block": "table"})]

    for b in BLOCKS:
        for side, deg in (("right", -60), ("left", 60)):
            add(
                f"rotate_{b}_block_{side}",
                f"take the {b} block and rotate it to the {side}",
                1,
                lambda s, e, b=b, d=deg: rotate_object(b, d, s, e),
                on_table(b),
            )
    for b in BLOCKS:
        for side, dx in (("right", 0.1), ("left", -0.1)):
            add(
                f"push_{b}_block_{side}",
                f"go push the {b} block {side}",
                1,
                lambda s, e, b=b, dx=dx: push_object(b, dx, 0.0, s, e),
                on_table(b),
            )
    add(
        "move_slider_left",
        "push the sliding door to the left side",
        2,
        lambda s, e: move_door_rel("base__slide", 0.15, s, e),
        [({"slider": "right", "grasped": 0}, {"slider": "left"})],
    )
    add(
        "move_slider_right",
        "push the sliding door to the right side",
        2,
        lambda s, e: move_door_rel("base__slide", -0.15, s, e),
        [({"slider": "left", "grasped": 0}, {"slider": "right"})],
    )
    add(
        "open_drawer",
        "pull the handle to open the drawer",
        3,
        lambda s, e: move_door_rel("base__drawer", 0.12, s, e),
        [({"drawer": "closed", "grasped": 0}, {"drawer": "open"})],
    )
    add(
        "close_drawer",
        "push the handle to close the drawer",
        3,
        lambda s, e: move_door_rel("base__drawer", -0.12, s, e),
        [({"drawer": "open", "grasped": 0}, {"drawer": "closed"})],
    )
    grab = {"grasped": 1}
    for b in BLOCKS:
        k = f"{b}_block"
        add(
            f"lift_{b}_block_table",
            f"grasp and lift the {b} block",
            4,
            lambda s, e, b=b: lift_object(b, 0.05, "base_link", s, e),
            [({k: "table", "grasped": 0}, {k: "grasped", **grab})],
        )
        add(
            f"lift_{b}_block_slider",
            f"lift the {b} block from the sliding cabinet",
            5,
            lambda s, e, b=b: lift_object(b, 0.03, "plank_link", s, e),
            [
                ({k: "slider_left", "slider": "right", "grasped": 0}, {k: "grasped", **grab}),
                ({k: "slider_right", "slider": "left", "grasped": 0}, {k: "grasped", **grab}),
            ],
        )
        add(
            f"lift_{b}_block_drawer",
            f"take the {b} block from the drawer",
            6,
            lambda s, e, b=b: lift_object(b, 0.05, "drawer_link", s, e),
            [({k: "drawer", "drawer": "open", "grasped": 0}, {k: "grasped", **grab})],
        )
    add(
        "place_in_slider",
        "store the grasped block in the sliding cabinet",
        7,
        lambda s, e: place_object("plank_link", s, e),
        [
            (
                {f"{b}_block": "grasped", "slider": side, "grasped": 1},
                {f"{b}_block": f"slider_{other}", "grasped": 0},
            )
            for b in BLOCKS
            for side, other in (("right", "left"), ("left", "right"))
        ],
    )
    add(
        "place_in_drawer",
        "store the grasped block in the drawer",
        7,
        lambda s, e: place_object("drawer_link", s, e),
        [
            (
                {f"{b}_block": "grasped", "drawer": "open", "grasped": 1},
                {f"{b}_block": "drawer", "grasped": 0},
            )
            for b in BLOCKS
        ],
    )
    for light, verb in (
        ("lightbulb", "use the switch to turn"),
        ("led", "press the button to turn"),
    ):
        noun = "light bulb" if light == "lightbulb" else "led light"
        add(
            f"turn_on_{light}",
            f"{verb} on the {noun}",
            8,
            lambda s, e, x=light: toggle_light(x, 0, 1, s, e),
            [({light: 0, "grasped": 0}, {light: 1})],
        )
        add(
            f"turn_off_{light}",
            f"{verb} off the {noun}",
            8,
            lambda s, e, x=light: toggle_light(x, 1, 0, s, e),
            [({light: 1, "grasped": 0}, {light: 0})],
        )
    slider = ["slider_right", "slider_left"]
    add(
        "push_into_drawer",
        "slide the block that it falls into the drawer",
        9,
        lambda s, e: push_object_into("base_link", "drawer_link", s, e),
        [
            (
                {
                    f"{b}_block": "table",
                    **{f"{o}_block": slider for o in BLOCKS if o != b},
                    "drawer": "open",
                    "grasped": 0,
                },
                {f"{b}_block": "drawer", "grasped": 0},
            )
            for b in BLOCKS
        ],
    )
    pairs = [(a, b) for a in BLOCKS for b in BLOCKS if a != b]
    add(
        "stack_block",
        "stack the blocks on top of each other",
        10,
        stack_objects,
        [
            (
                {f"{a}_block": "grasped", f"{b}_block": "table", "grasped": 1},
                {f"{a}_block": "stacked_top", f"{b}_block": "stacked_bottom", "grasped": 0},
            )
            for a, b in pairs
        ],
    )
    add(
        "unstack_block",
        "remove the top block",
        11,
        unstack_objects,
        [
            (
                {f"{a}_block": "stacked_top", f"{b}_block": "stacked_bottom", "grasped": 0},
                {f"{a}_block": "table", f"{b}_block": "table"},
            )
            for a, b in pairs
        ],
    )
    return out


TASKS: dict[str, Task] = _tasks()
TASK_NAMES: tuple[str, ...] = tuple(TASKS)


# ---------------------------------------------------------------------------------------------
# symbolic chains (CALVIN's evaluation/multistep_sequences.py)
SymState = dict[str, Any]


def _holds(state: SymState, condition: dict[str, Any]) -> bool:
    return all(
        state[k] in v if isinstance(v, list) else state[k] == v for k, v in condition.items()
    )


def next_states(state: SymState, task: str) -> list[SymState]:
    """The symbolic states ``task`` can lead to from ``state`` (empty: infeasible there)."""
    out = []
    for condition, effect in TASKS[task].variants:
        if _holds(state, condition):
            nxt = {**state, **effect}
            out.append(nxt)
    return out


def initial_states() -> list[SymState]:
    """CALVIN's evaluation start states: lights, slider, drawer, and each block on the table or in
    one side of the cabinet (1-2 blocks on the table, at most one per cabinet side)."""
    keys = (
        "led",
        "lightbulb",
        "slider",
        "drawer",
        "red_block",
        "blue_block",
        "pink_block",
        "grasped",
    )
    where = ["table", "slider_right", "slider_left"]
    values = ([0, 1], [0, 1], ["right", "left"], ["closed", "open"], where, where, where, [0])
    out = []
    for combo in product(*values):
        blocks = list(combo[4:7])
        if (
            blocks.count("table") in (1, 2)
            and blocks.count("slider_right") < 2
            and blocks.count("slider_left") < 2
        ):
            out.append(dict(zip(keys, combo, strict=True)))
    return out


def check_sequence(state: SymState, seq: list[str]) -> bool:
    """Each task is feasible (with one outcome) in turn and no category repeats."""
    for task in seq:
        nxt = next_states(state, task)
        if len(nxt) != 1:
            return False
        state = nxt[0]
    cats = [TASKS[t].category for t in seq]
    return len(cats) == len(set(cats))


def _key(state: SymState) -> tuple:
    return tuple(sorted(state.items()))


def _count(key: tuple, used: frozenset[int], depth: int, memo: dict) -> int:
    """Number of feasible task sequences of ``depth`` from the state ``key`` avoiding ``used``."""
    if depth == 0:
        return 1
    if (key, used, depth) not in memo:
        state, total = dict(key), 0
        for t in TASK_NAMES:
            nxt = next_states(state, t)
            if TASKS[t].category not in used and len(nxt) == 1:
                total += _count(_key(nxt[0]), used | {TASKS[t].category}, depth - 1, memo)
        memo[key, used, depth] = total
    return memo[key, used, depth]


def sample_chains(n: int, seed: int, length: int = 5) -> list[tuple[SymState, tuple[str, ...]]]:
    """``n`` (initial state, task sequence) pairs as CALVIN's ``get_sequences``: start states spread
    evenly over CALVIN's start states, each sequence uniform among the feasible ones (what CALVIN's
    rejection sampler draws; here drawn exactly by counting)."""
    rng = np.random.default_rng(seed)
    states = initial_states()
    order = rng.permutation(len(states))
    memo: dict = {}
    out = []
    for i in range(n):
        state = start = states[order[i % len(states)]]
        used: frozenset[int] = frozenset()
        seq = []
        for depth in range(length, 0, -1):
            options, weights = [], []
            for t in TASK_NAMES:
                nxt = next_states(state, t)
                if TASKS[t].category not in used and len(nxt) == 1:
                    options.append((t, nxt[0]))
                    weights.append(
                        _count(_key(nxt[0]), used | {TASKS[t].category}, depth - 1, memo)
                    )
            w = np.asarray(weights, dtype=np.float64)
            t, state = options[rng.choice(len(options), p=w / w.sum())]
            used = used | {TASKS[t].category}
            seq.append(t)
        out.append((deepcopy(start), tuple(seq)))
    return out


def start_states_for(task: str, depth: int = 2) -> list[SymState]:
    """Symbolic states (reachable from CALVIN's start states in at most ``depth`` tasks) where
    ``task`` is feasible; single-task episodes start from one of them."""
    frontier = initial_states()
    seen = {tuple(sorted(s.items())): s for s in frontier}
    for _ in range(depth):
        new = []
        for s in frontier:
            for t in TASK_NAMES:
                for nxt in next_states(s, t):
                    key = tuple(sorted(nxt.items()))
                    if key not in seen:
                        seen[key] = nxt
                        new.append(nxt)
        frontier = new
    return [s for s in seen.values() if next_states(s, task)]
