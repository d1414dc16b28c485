"""The four task suites (LIBERO's spatial / object / goal / long) and their seeded layouts.

A task fixes the scene (which objects and fixtures), the goal (a BDDL-like conjunction, see
``language``), several paraphrased instructions, the initial articulation (drawer opening, stove
knob) and a layout sampler. Initial state ``i`` of a task is ``layout(rng(suite, task, i))``:
seeds 0..49 are the benchmark's 50 fixed initial states (any other seed is a fresh layout).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from sa_moe.plugins.envs.base import EnvError
from sa_moe.plugins.envs.tabletop.language import Goal, parse_goal
from sa_moe.plugins.envs.tabletop.objects import CATALOGUE, DRAWER_TRAVEL, FIXTURES, KNOB_RANGE

SUITES = ("spatial", "object", "goal", "long")
# LIBERO's per-suite step limits (OpenVLA evaluation protocol), at 20 Hz.
MAX_STEPS = {"spatial": 220, "object": 280, "goal": 300, "long": 520}
NUM_INIT_STATES = 50

# Usable table area for free objects (x, y ranges) [m]; the front camera looks along +y.
TABLE_X = (-0.36, 0.36)
TABLE_Y = (-0.28, 0.3)
FREE_Y = (-0.26, 0.06)  # the front band, where loose objects are laid out
FIXTURE_GAP = 0.04  # clearance between a loose object and a fixture [m]


@dataclass(frozen=True)
class Pose:
    """Where an object starts: table position (x, y, yaw) or, with ``on``, offsets on a support."""

    x: float
    y: float
    yaw: float = 0.0
    on: str | None = None  # support instance ("cookie_box", "stove", "cabinet", "cabinet_drawer")


@dataclass
class Layout:
    """One initial state: poses of every object and fixture, drawer opening [m], knob angle [rad]."""

    poses: dict[str, Pose]
    drawer: float = 0.0
    knob: float = 0.0


@dataclass(frozen=True)
class TaskSpec:
    """One task of a suite.

    objects: instance name -> catalogue key (movables and plates); fixtures: fixture instances
    ("cabinet", "stove", "basket"); goal: BDDL-like goal text; instructions: paraphrases, the first
    is the canonical one; layout: rng -> Layout.
    """

    suite: str
    index: int
    name: str
    objects: dict[str, str]
    fixtures: tuple[str, ...]
    goal_text: str
    instructions: tuple[str, ...]
    layout: Callable[[np.random.Generator], Layout]
    init_drawer: float = 0.0
    init_knob: float = 0.0
    meta: dict[str, str] = field(default_factory=dict)
    #: seeds the task's initial states (the index it was defined with), so reordering a suite to
    #: LIBERO's order keeps every task's 50 states; -1 = ``index``
    state_key: int = -1

    @property
    def goal(self) -> Goal:
        """The parsed goal."""
        return parse_goal(self.goal_text)

    @property
    def max_steps(self) -> int:
        """LIBERO's step limit for this task's suite."""
        return MAX_STEPS[self.suite]


# --------------------------------------------------------------------------- layout sampling


def _footprint(name: str, objects: dict[str, str]) -> float:
    key = objects.get(name, name)
    kind = CATALOGUE.get(key) or FIXTURES[key]
    return kind.footprint


class _Sampler:
    """Rejection sampler of non-overlapping footprints on the table."""

    def __init__(
        self, rng: np.random.Generator, objects: dict[str, str], fixtures: dict[str, Pose]
    ):
        self.rng, self.objects = rng, objects
        self.disks: list[tuple[float, float, float]] = []
        self.boxes: list[tuple[float, float, float, float]] = []  # x0, y0, x1, y1
        for f, p in fixtures.items():
            hx, hy = FIXTURES[f].half[:2]
            self.boxes.append((p.x - hx, p.y - hy, p.x + hx, p.y + hy))
            if f == "cabinet":  # keep the drawer's sweep and the handle's approach free
                self.boxes.append((p.x - 0.1, p.y - hy - DRAWER_TRAVEL - 0.04, p.x + 0.1, p.y))
            if f == "stove":  # the knob sticks out a little at the front right
                self.boxes.append((p.x + 0.03, p.y - hy - 0.02, p.x + 0.09, p.y - hy + 0.03))

    def free(self, x: float, y: float, r: float, gap: float = 0.02) -> bool:
        if not (TABLE_X[0] + r <= x <= TABLE_X[1] - r and TABLE_Y[0] + r <= y <= TABLE_Y[1] - r):
            return False
        for cx, cy, cr in self.disks:
            if math.hypot(x - cx, y - cy) < r + cr + gap:
                return False
        for x0, y0, x1, y1 in self.boxes:
            dx = max(x0 - x, 0.0, x - x1)
            dy = max(y0 - y, 0.0, y - y1)
            if math.hypot(dx, dy) < r + FIXTURE_GAP:  # room for the opened fingers
                return False
        return True

    def take(self, x: float, y: float, r: float) -> None:
        self.disks.append((x, y, r))

    def place(
        self,
        name: str,
        xr: tuple[float, float] = TABLE_X,
        yr: tuple[float, float] = FREE_Y,
        away: tuple[tuple[float, float, float], ...] = (),
        tries: int = 400,
    ) -> Pose:
        r = _footprint(name, self.objects)
        for _ in range(tries):
            x, y = float(self.rng.uniform(*xr)), float(self.rng.uniform(*yr))
            if self.free(x, y, r) and all(math.hypot(x - ax, y - ay) >= d for ax, ay, d in away):
                self.take(x, y, r)
                return Pose(x, y, self.yaw())
        raise _NoFit(f"no free place for {name!r} after {tries} tries")

    def at(self, name: str, x: float, y: float) -> Pose | None:
        r = _footprint(name, self.objects)
        if not self.free(x, y, r):
            return None
        self.take(x, y, r)
        return Pose(x, y, self.yaw())

    def yaw(self) -> float:
        return float(self.rng.uniform(-0.35, 0.35))

    def jitter(self, v: float, d: float = 0.02) -> float:
        return v + float(self.rng.uniform(-d, d))


def _fixture_poses(
    rng: np.random.Generator, slots: dict[str, tuple[float, float]]
) -> dict[str, Pose]:
    return {
        f: Pose(x + float(rng.uniform(-0.02, 0.02)), y + float(rng.uniform(-0.015, 0.015)))
        for f, (x, y) in slots.items()
    }


def _retry(
    build: Callable[[np.random.Generator], Layout],
) -> Callable[[np.random.Generator], Layout]:
    """Re-draw a layout whose constrained placements did not fit (deterministic given the rng)."""

    def layout(rng: np.random.Generator) -> Layout:
        last: Exception | None = None
        for _ in range(50):
            try:
                return build(rng)
            except _NoFit as e:
                last = e
        raise EnvError(f"tabletop layout: could not fit the scene after 50 draws ({last})")

    return layout


class _NoFit(Exception):
    pass


def _need(p: Pose | None, what: str) -> Pose:
    if p is None:
        raise _NoFit(what)
    return p


# --------------------------------------------------------------------------- spatial suite

_SPATIAL_OBJECTS = {
    "black_bowl_1": "black_bowl",
    "black_bowl_2": "black_bowl",
    "plate": "plate",
    "ramekin": "ramekin",
    "cookie_box": "cookie_box",
}
_SPATIAL_FIXTURES = ("cabinet", "stove")
_SPATIAL_SLOTS = {"cabinet": (-0.22, 0.2), "stove": (0.22, 0.2)}

# (task name, relation phrase)
_SPATIAL = (
    ("between_plate_ramekin", "between the plate and the ramekin"),
    ("next_to_ramekin", "next to the ramekin"),
    ("table_center", "from the table center"),
    ("on_cookie_box", "on the cookie box"),
    ("in_drawer", "in the drawer of the wooden cabinet"),
    ("on_ramekin", "on the ramekin"),
    ("next_to_cookie_box", "next to the cookie box"),
    ("on_stove", "on the stove"),
    ("next_to_plate", "next to the plate"),
    ("on_cabinet", "on top of the wooden cabinet"),
)


def _spatial_layout(relation: str) -> Callable[[np.random.Generator], Layout]:
    def build(rng: np.random.Generator) -> Layout:
        fx = _fixture_poses(rng, _SPATIAL_SLOTS)
        s = _Sampler(rng, _SPATIAL_OBJECTS, fx)
        poses: dict[str, Pose] = dict(fx)
        drawer = 0.0
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        anchor: tuple[float, float] = (0.0, 0.0)
        if relation == "between_plate_ramekin":
            x0, y0 = s.jitter(-0.14, 0.06), s.jitter(-0.12, 0.06)
            poses["plate"] = _need(s.at("plate", x0, y0), "plate")
            poses["ramekin"] = _need(s.at("ramekin", x0 + 0.27, s.jitter(y0, 0.03)), "ramekin")
            mx = (poses["plate"].x + poses["ramekin"].x) / 2
            my = (poses["plate"].y + poses["ramekin"].y) / 2
            poses["black_bowl_1"] = _need(s.at("black_bowl_1", mx, my), "bowl")
            anchor = (mx, my)
        elif relation in ("next_to_ramekin", "next_to_cookie_box", "next_to_plate"):
            ref = {"next_to_ramekin": "ramekin", "next_to_cookie_box": "cookie_box"}.get(
                relation, "plate"
            )
            poses[ref] = s.place(ref, xr=(-0.2, 0.2))
            off = {"ramekin": 0.1, "cookie_box": 0.15, "plate": 0.125}[ref]
            p = s.at("black_bowl_1", poses[ref].x + side * off, s.jitter(poses[ref].y, 0.01))
            if p is None:
                p = s.at("black_bowl_1", poses[ref].x - side * off, poses[ref].y)
            poses["black_bowl_1"] = _need(p, "bowl next to " + ref)
            anchor = (poses[ref].x, poses[ref].y)
        elif relation == "table_center":
            poses["black_bowl_1"] = _need(
                s.at("black_bowl_1", s.jitter(0.0, 0.015), s.jitter(-0.05, 0.015)), "bowl"
            )
            anchor = (poses["black_bowl_1"].x, poses["black_bowl_1"].y)
        elif relation in ("on_cookie_box", "on_ramekin"):
            ref = "cookie_box" if relation == "on_cookie_box" else "ramekin"
            poses[ref] = s.place(ref)
            poses["black_bowl_1"] = Pose(0.0, 0.0, s.yaw(), on=ref)
            anchor = (poses[ref].x, poses[ref].y)
        elif relation == "in_drawer":
            drawer = DRAWER_TRAVEL
            poses["black_bowl_1"] = Pose(0.0, 0.0, s.yaw(), on="cabinet_drawer")
            anchor = (fx["cabinet"].x, fx["cabinet"].y - 0.2)
        elif relation == "on_stove":
            poses["black_bowl_1"] = Pose(0.0, 0.0, s.yaw(), on="stove")
            anchor = (fx["stove"].x, fx["stove"].y)
        elif relation == "on_cabinet":
            poses["black_bowl_1"] = Pose(
                s.jitter(0.0, 0.02), s.jitter(0.0, 0.015), s.yaw(), on="cabinet"
            )
            anchor = (fx["cabinet"].x, fx["cabinet"].y)
        else:  # pragma: no cover - table is static
            raise AssertionError(relation)
        # The distractor bowl: clearly elsewhere, never satisfying the relation.
        b1 = poses["black_bowl_1"]
        b1xy = (b1.x, b1.y) if b1.on is None else anchor
        away = ((b1xy[0], b1xy[1], 0.22), (anchor[0], anchor[1], 0.22))
        poses["black_bowl_2"] = s.place("black_bowl_2", away=away)
        for name in ("plate", "ramekin", "cookie_box"):
            if name not in poses:
                poses[name] = s.place(name)
        return Layout(poses, drawer=drawer)

    return _retry(build)


def _spatial_tasks() -> list[TaskSpec]:
    tasks = []
    for i, (name, rel) in enumerate(_SPATIAL):
        tasks.append(
            TaskSpec(
                suite="spatial",
                index=i,
                name=name,
                objects=dict(_SPATIAL_OBJECTS),
                fixtures=_SPATIAL_FIXTURES,
                goal_text="(And (On black_bowl_1 plate))",
                instructions=(
                    f"pick up the black bowl {rel} and place it on the plate",
                    f"put the black bowl {rel} on the plate",
                    f"take the black bowl {rel} and set it down on the plate",
                    f"move the black bowl {rel} onto the plate",
                ),
                layout=_spatial_layout(name),
                meta={"relation": rel},
            )
        )
    return tasks


# --------------------------------------------------------------------------- object suite

_GROCERIES = (
    "alphabet_soup",
    "cream_cheese",
    "salad_dressing",
    "bbq_sauce",
    "ketchup",
    "tomato_sauce",
    "butter",
    "milk",
    "chocolate_pudding",
    "orange_juice",
)


def _object_layout(objects: dict[str, str]) -> Callable[[np.random.Generator], Layout]:
    def build(rng: np.random.Generator) -> Layout:
        slot = (0.22, 0.16) if rng.uniform() < 0.5 else (-0.22, 0.16)
        fx = _fixture_poses(rng, {"basket": slot})
        s = _Sampler(rng, objects, fx)
        poses: dict[str, Pose] = dict(fx)
        for name in objects:
            poses[name] = s.place(name, yr=(-0.25, 0.2))
        return Layout(poses)

    return _retry(build)


def _object_tasks() -> list[TaskSpec]:
    tasks = []
    for i, target in enumerate(_GROCERIES):
        # Four distractors, fixed per task (LIBERO-object keeps the scene per task).
        others = [g for g in _GROCERIES if g != target]
        pick = np.random.default_rng(1000 + i).choice(len(others), size=4, replace=False)
        objects = {target: target} | {others[j]: others[j] for j in sorted(pick)}
        noun = CATALOGUE[target].noun
        tasks.append(
            TaskSpec(
                suite="object",
                index=i,
                name=f"{target}_in_basket",
                objects=objects,
                fixtures=("basket",),
                goal_text=f"(And (In {target} basket))",
                instructions=(
                    f"pick up the {noun} and place it in the basket",
                    f"put the {noun} in the basket",
                    f"grab the {noun} and drop it into the basket",
                    f"place the {noun} inside the basket",
                ),
                layout=_object_layout(objects),
            )
        )
    return tasks


# --------------------------------------------------------------------------- goal suite

_GOAL_OBJECTS = {
    "black_bowl_1": "black_bowl",
    "plate": "plate",
    "cream_cheese": "cream_cheese",
    "wine_bottle": "wine_bottle",
}
_GOAL_SLOTS = {"cabinet": (-0.22, 0.2), "stove": (0.22, 0.2)}

_GOALS = (
    ("open_drawer", "(And (Open cabinet_drawer))", ("open the drawer of the cabinet", "pull the drawer open", "open the drawer")),
    ("bowl_on_stove", "(And (On black_bowl_1 stove))", ("put the bowl on the stove", "place the black bowl on the stove", "set the bowl down on the stove")),
    ("bowl_on_plate", "(And (On black_bowl_1 plate))", ("put the bowl on the plate", "place the black bowl on the plate", "move the bowl onto the plate")),
    ("cheese_in_bowl", "(And (In cream_cheese black_bowl_1))", ("put the cream cheese in the bowl", "place the cream cheese inside the black bowl", "drop the cream cheese into the bowl")),
    ("turn_on_stove", "(And (TurnOn stove))", ("turn on the stove", "switch the stove on", "turn the stove knob to on")),
    ("bowl_on_cabinet", "(And (On black_bowl_1 cabinet))", ("put the bowl on top of the cabinet", "place the black bowl on the cabinet", "set the bowl on top of the wooden cabinet")),
    ("cheese_on_plate", "(And (On cream_cheese plate))", ("put the cream cheese on the plate", "place the cream cheese onto the plate", "move the cream cheese to the plate")),
    ("wine_on_cabinet", "(And (On wine_bottle cabinet))", ("put the wine bottle on top of the cabinet", "place the wine bottle on the cabinet", "set the wine bottle on top of the wooden cabinet")),
    ("cheese_on_cabinet", "(And (On cream_cheese cabinet))", ("put the cream cheese on top of the cabinet", "place the cream cheese on the cabinet", "set the cream cheese on top of the wooden cabinet")),
    ("open_drawer_bowl_inside", "(And (Open cabinet_drawer) (In black_bowl_1 cabinet_drawer))", ("open the drawer and put the bowl inside", "open the drawer, then place the black bowl in it", "pull the drawer open and put the bowl in the drawer")),
)  # fmt: skip


def _goal_layout(rng: np.random.Generator) -> Layout:
    fx = _fixture_poses(rng, _GOAL_SLOTS)
    s = _Sampler(rng, _GOAL_OBJECTS, fx)
    poses: dict[str, Pose] = dict(fx)
    for name in _GOAL_OBJECTS:
        poses[name] = s.place(name)
    return Layout(poses)


def _goal_tasks() -> list[TaskSpec]:
    return [
        TaskSpec(
            suite="goal",
            index=i,
            name=name,
            objects=dict(_GOAL_OBJECTS),
            fixtures=("cabinet", "stove"),
            goal_text=goal,
            instructions=instr,
            layout=_retry(_goal_layout),
        )
        for i, (name, goal, instr) in enumerate(_GOALS)
    ]


# --------------------------------------------------------------------------- long suite


def _long_layout(
    objects: dict[str, str], slots: dict[str, tuple[float, float]], drawer: float, knob: float
) -> Callable[[np.random.Generator], Layout]:
    def build(rng: np.random.Generator) -> Layout:
        fx = _fixture_poses(rng, slots)
        s = _Sampler(rng, objects, fx)
        poses: dict[str, Pose] = dict(fx)
        for name in objects:
            poses[name] = s.place(name, yr=(-0.25, 0.06))
        return Layout(poses, drawer=drawer, knob=knob)

    return _retry(build)


_CAB_STOVE = {"cabinet": (-0.22, 0.2), "stove": (0.22, 0.2)}
_BASKET_R = {"basket": (0.22, 0.16)}
_LONG = (
    ("bowl_in_drawer_close", {"black_bowl_1": "black_bowl", "plate": "plate", "butter": "butter"}, {"cabinet": (-0.2, 0.2)}, DRAWER_TRAVEL, 0.0,
     "(And (In black_bowl_1 cabinet_drawer) (Close cabinet_drawer))",
     ("put the black bowl in the drawer and close it", "place the bowl inside the open drawer, then shut the drawer", "put the bowl into the drawer and push the drawer closed")),
    ("stove_on_bowl_on_stove", {"black_bowl_1": "black_bowl", "plate": "plate", "ketchup": "ketchup"}, {"stove": (0.2, 0.2)}, 0.0, 0.0,
     "(And (TurnOn stove) (On black_bowl_1 stove))",
     ("turn on the stove and put the black bowl on it", "switch on the stove, then place the bowl on it", "turn the stove on and set the black bowl on top of it")),
    ("cheese_butter_basket", {"cream_cheese": "cream_cheese", "butter": "butter", "milk": "milk", "ketchup": "ketchup"}, _BASKET_R, 0.0, 0.0,
     "(And (In cream_cheese basket) (In butter basket))",
     ("put both the cream cheese and the butter in the basket", "place the cream cheese and the butter in the basket", "put the cream cheese in the basket, then the butter")),
    ("soup_sauce_basket", {"alphabet_soup": "alphabet_soup", "tomato_sauce": "tomato_sauce", "orange_juice": "orange_juice", "cream_cheese": "cream_cheese"}, _BASKET_R, 0.0, 0.0,
     "(And (In alphabet_soup basket) (In tomato_sauce basket))",
     ("put both the alphabet soup and the tomato sauce in the basket", "place the alphabet soup and the tomato sauce in the basket", "put the alphabet soup in the basket, then the tomato sauce")),
    ("open_drawer_cheese_inside", {"cream_cheese": "cream_cheese", "black_bowl_1": "black_bowl", "plate": "plate"}, {"cabinet": (-0.2, 0.2)}, 0.0, 0.0,
     "(And (Open cabinet_drawer) (In cream_cheese cabinet_drawer))",
     ("open the drawer and put the cream cheese inside", "pull the drawer open, then place the cream cheese in it", "open the drawer and drop the cream cheese into it")),
    ("bowl_on_plate_stove_on", {"black_bowl_1": "black_bowl", "plate": "plate", "butter": "butter"}, _CAB_STOVE, 0.0, 0.0,
     "(And (On black_bowl_1 plate) (TurnOn stove))",
     ("put the black bowl on the plate and turn on the stove", "place the bowl on the plate, then switch on the stove", "move the black bowl onto the plate and turn the stove on")),
    ("mug_plate_pudding_basket", {"yellow_mug": "yellow_mug", "plate": "plate", "chocolate_pudding": "chocolate_pudding", "milk": "milk"}, _BASKET_R, 0.0, 0.0,
     "(And (On yellow_mug plate) (In chocolate_pudding basket))",
     ("put the yellow mug on the plate and the chocolate pudding in the basket", "place the yellow mug on the plate, then put the chocolate pudding in the basket", "set the mug on the plate and drop the chocolate pudding into the basket")),
    ("stove_off_wine_cabinet", {"wine_bottle": "wine_bottle", "black_bowl_1": "black_bowl", "cream_cheese": "cream_cheese"}, _CAB_STOVE, 0.0, 1.3,
     "(And (TurnOff stove) (On wine_bottle cabinet))",
     ("turn off the stove and put the wine bottle on top of the cabinet", "switch the stove off, then place the wine bottle on the cabinet", "turn the stove off and set the wine bottle on top of the wooden cabinet")),
    ("stack_cubes_on_plate", {"red_cube": "red_cube", "blue_cube": "blue_cube", "plate": "plate", "black_bowl_1": "black_bowl"}, {"stove": (0.22, 0.2)}, 0.0, 0.0,
     "(And (On red_cube plate) (On blue_cube red_cube))",
     ("put the red cube on the plate and stack the blue cube on it", "place the red cube on the plate, then put the blue cube on top of the red cube", "set the red cube on the plate and stack the blue cube on the red cube")),
    ("close_drawer_ketchup_basket", {"ketchup": "ketchup", "butter": "butter", "tomato_sauce": "tomato_sauce"}, {"cabinet": (-0.22, 0.2), "basket": (0.22, 0.16)}, 0.09, 0.0,
     "(And (Close cabinet_drawer) (In ketchup basket))",
     ("close the drawer and put the ketchup in the basket", "shut the drawer, then place the ketchup in the basket", "push the drawer closed and drop the ketchup into the basket")),
)  # fmt: skip


def _long_tasks() -> list[TaskSpec]:
    return [
        TaskSpec(
            suite="long",
            index=i,
            name=name,
            objects=dict(objs),
            fixtures=tuple(slots),
            goal_text=goal,
            instructions=instr,
            layout=_long_layout(objs, slots, drawer, knob),
            init_drawer=drawer,
            init_knob=knob,
        )
        for i, (name, objs, slots, drawer, knob, goal, instr) in enumerate(_LONG)
    ]


#: Task order of the goal and long suites: LIBERO's (``libero_goal``, ``libero_10`` in LIBERO's
#: ``libero_suite_task_map.py``) where the same task exists here, so index k names the same task in
#: both; tasks LIBERO has and we do not (push the plate, the wine rack; the caddy, microwave and
#: moka-pot scenes) leave their index to one of ours. spatial and object match LIBERO as defined.
LIBERO_ORDER: dict[str, tuple[str, ...]] = {
    "goal": (
        "open_drawer",  # open_the_middle_drawer_of_the_cabinet
        "bowl_on_stove",  # put_the_bowl_on_the_stove
        "wine_on_cabinet",  # put_the_wine_bottle_on_top_of_the_cabinet
        "open_drawer_bowl_inside",  # open_the_top_drawer_and_put_the_bowl_inside
        "bowl_on_cabinet",  # put_the_bowl_on_top_of_the_cabinet
        "cheese_on_plate",  # (LIBERO: push_the_plate_to_the_front_of_the_stove)
        "cheese_in_bowl",  # put_the_cream_cheese_in_the_bowl
        "turn_on_stove",  # turn_on_the_stove
        "bowl_on_plate",  # put_the_bowl_on_the_plate
        "cheese_on_cabinet",  # (LIBERO: put_the_wine_bottle_on_the_rack)
    ),
    "long": (
        "soup_sauce_basket",  # put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket
        "cheese_butter_basket",  # put_both_the_cream_cheese_box_and_the_butter_in_the_basket
        "stove_on_bowl_on_stove",  # turn_on_the_stove_and_put_the_moka_pot_on_it (a bowl here)
        "bowl_in_drawer_close",  # put_the_black_bowl_in_the_bottom_drawer_of_the_cabinet_and_close_it
        "open_drawer_cheese_inside",  # (LIBERO: the two mugs on the plates)
        "bowl_on_plate_stove_on",  # (LIBERO: the book in the caddy)
        "mug_plate_pudding_basket",  # put_the_white_mug_on_the_plate_and_the_chocolate_pudding...
        "stove_off_wine_cabinet",  # (LIBERO: soup and cream cheese in the basket)
        "stack_cubes_on_plate",  # (LIBERO: both moka pots on the stove)
        "close_drawer_ketchup_basket",  # (LIBERO: the mug in the microwave)
    ),
}


def _libero_order(suite: str, tasks: list[TaskSpec]) -> list[TaskSpec]:
    by_name = {t.name: t for t in tasks}
    order = LIBERO_ORDER[suite]
    assert sorted(order) == sorted(by_name), (suite, order)
    return [replace(by_name[n], index=i, state_key=by_name[n].index) for i, n in enumerate(order)]


TASKS: dict[str, list[TaskSpec]] = {
    "spatial": _spatial_tasks(),
    "object": _object_tasks(),
    "goal": _libero_order("goal", _goal_tasks()),
    "long": _libero_order("long", _long_tasks()),
}


def tasks_in_definition_order(suite: str) -> list[int]:
    """Task indices of ``suite`` in the order the tasks were defined (the order the shipped
    assets were generated in, before goal/long followed LIBERO's), so regenerating them stays
    byte-identical."""
    tasks = TASKS[suite]
    return sorted(
        range(len(tasks)),
        key=lambda i: tasks[i].index if tasks[i].state_key < 0 else tasks[i].state_key,
    )


def get_task(suite: str, task: int | str) -> TaskSpec:
    """Look a task up by suite and index (or name); raises EnvError listing what exists."""
    if suite not in TASKS:
        raise EnvError(f"tabletop: unknown suite {suite!r}; available: {', '.join(SUITES)}")
    tasks = TASKS[suite]
    if isinstance(task, str):
        for t in tasks:
            if t.name == task:
                return t
        raise EnvError(
            f"tabletop: suite {suite!r} has no task {task!r}; tasks: {', '.join(t.name for t in tasks)}"
        )
    if not isinstance(task, int | np.integer) or not 0 <= int(task) < len(tasks):
        raise EnvError(
            f"tabletop: task index {task!r} out of range for suite {suite!r} (0..{len(tasks) - 1})"
        )
    return tasks[int(task)]


def initial_layout(spec: TaskSpec, seed: int) -> Layout:
    """The seeded initial state ``seed`` of a task (0..49 are the benchmark's fixed states)."""
    key = spec.index if spec.state_key < 0 else spec.state_key
    rng = np.random.default_rng([SUITES.index(spec.suite), key, int(seed)])
    lay = spec.layout(rng)
    if spec.suite != "spatial":
        lay.drawer, lay.knob = spec.init_drawer, spec.init_knob
    lay.knob = float(min(max(lay.knob, 0.0), KNOB_RANGE))
    return lay
