"""Scripted experts: waypoint state machines that solve any tabletop goal from privileged state.

The expert walks the goal's terms in order and, for the first term that does not hold, plans a
skill: pick-and-place (On / In), pull or push the drawer by its handle (Open / Close) or grasp and
twist the stove knob (TurnOn / TurnOff). Waypoint targets are read from the simulator when each
waypoint starts, so a nudged object is still reached. A failed grasp or a term that does not hold
after its skill is re-planned (up to three times per term).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sa_moe.plugins.envs.tabletop import objects as O
from sa_moe.plugins.envs.tabletop.geometry import (
    POS_SCALE,
    ROT_SCALE,
    quat_conj,
    quat_mul,
    quat_to_rotvec,
    quat_yaw,
    yaw_quat,
)
from sa_moe.plugins.envs.tabletop.language import Predicate
from sa_moe.plugins.envs.tabletop.scene import FINGER_OPEN

#: the env these functions drive (not imported: the env imports this module)
TabletopEnv = Any

Target = Callable[[], tuple[np.ndarray, float]]  # -> (TCP position [3], yaw [rad])

PAD_HALF_HEIGHT = 0.02
MAX_ATTEMPTS = 3


@dataclass
class _Move:
    target: Target
    grip: float
    vmax: float = 0.8
    tol: float = 0.003
    resolved: tuple[np.ndarray, float] | None = None


@dataclass
class _Grip:
    grip: float
    steps: int
    until: Callable[[], bool] | None = None  # done early once true (after at least one step)
    required: bool = False  # if ``until`` never holds, the skill failed: re-plan
    count: int = 0


@dataclass
class _Wait:
    steps: int
    count: int = 0


@dataclass
class _Plan:
    term: Predicate | None
    steps: deque = field(default_factory=deque)


class ScriptedDemonstrator:
    """A policy ``obs -> action`` (7,) for one :class:`TabletopEnv` episode."""

    def __init__(self, env: TabletopEnv, action_repeat: int = 1) -> None:
        self.env = env
        self.repeat = max(1, int(action_repeat))
        self.plan: _Plan | None = None
        self.attempts: dict[str, int] = {}
        self.hold_grip = -1.0

    # ------------------------------------------------------------------ policy

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Next action for the current state (``obs`` is not needed: the expert is privileged)."""
        for _ in range(64):
            if self.plan is None or not self.plan.steps:
                self._replan()
                if self.plan is None:
                    return self._hold(self.hold_grip)
            step = self.plan.steps[0]
            act = self._act(step)
            if act is not None:
                return act
            self.plan.steps.popleft()
        return self._hold(self.hold_grip)

    def _act(self, step: object) -> np.ndarray | None:
        env = self.env
        if isinstance(step, _Move):
            if step.resolved is None:
                step.resolved = step.target()
            pos, yaw = step.resolved
            cur = env.tcp_pos()
            err = pos - cur
            q = env.tcp_quat()
            rv = quat_to_rotvec(quat_mul(yaw_quat(yaw), quat_conj(q)))
            if np.linalg.norm(err) < step.tol and np.linalg.norm(rv) < 0.02:
                return None
            a = np.zeros(7)
            a[:3] = np.clip(err / (POS_SCALE * self.repeat), -step.vmax, step.vmax)
            a[3:6] = np.clip(rv / (ROT_SCALE * self.repeat), -0.6, 0.6)
            a[6] = step.grip
            return a
        if isinstance(step, _Grip):
            if step.count > 0 and step.until is not None and step.until():
                return None
            if step.count >= step.steps:
                if step.required:
                    self.plan = None  # the grasp failed: re-plan this term
                    return self._hold(-1.0)
                return None
            step.count += 1
            self.hold_grip = step.grip
            return self._hold(step.grip)
        if isinstance(step, _Wait):
            if step.count >= step.steps:
                return None
            step.count += 1
            return self._hold(self.hold_grip)
        raise AssertionError(step)

    def _hold(self, grip: float) -> np.ndarray:
        a = np.zeros(7)
        a[6] = grip
        return a

    # ------------------------------------------------------------------ planning

    def _replan(self) -> None:
        env = self.env
        term = next((t for t in env.goal.terms if not t.holds(env)), None)
        if term is None:
            self.plan = None
            return
        key = str(term)
        self.attempts[key] = self.attempts.get(key, 0) + 1
        if self.attempts[key] > MAX_ATTEMPTS:
            self.plan = None
            return
        steps: deque = deque()
        if env.held is not None:  # never start a skill holding something
            steps.append(_Grip(-1.0, 3))
        if self.attempts[key] > 1:  # a retry: back off upwards first
            steps.append(self._move_up(self._travel_z(None), -1.0))
        op, args = term.op, term.args
        if op in ("On", "In"):
            if args[1] == "cabinet_drawer" and not env.is_open("cabinet_drawer"):
                steps.extend(self._drawer(O.DRAWER_TRAVEL - 0.005))
            steps.extend(self._pick_place(args[0], args[1], op))
        elif op == "Open":
            steps.extend(self._drawer(O.DRAWER_TRAVEL - 0.005))
        elif op == "Close":
            steps.extend(self._drawer(0.0))
        elif op == "TurnOn":
            steps.extend(self._knob(1.2))
        else:
            steps.extend(self._knob(0.0))
        steps.append(_Wait(6))  # let things settle before the term is checked again
        self.plan = _Plan(term, steps)

    def _scene_top(self, exclude: str | None) -> float:
        env = self.env
        top = 0.0
        for f in env.spec.fixtures:
            top = max(
                top, {"cabinet": O.CABINET_TOP, "stove": O.KNOB_TOP, "basket": O.BASKET_RIM}[f]
            )
        for n in env.movables:
            if n != exclude:
                top = max(top, env.bottom_z(n) + O.CATALOGUE[env.spec.objects[n]].height)
        return top

    def _travel_z(self, carried: str | None) -> float:
        below = self._grasp_offset(carried) if carried else PAD_HALF_HEIGHT
        return min(self._scene_top(carried) + below + 0.04, 0.48)

    def _grasp_offset(self, name: str) -> float:
        """Height of the TCP above the object's bottom when grasping it [m]."""
        return max(O.CATALOGUE[self.env.spec.objects[name]].height - 0.025, 0.021)

    def _grasp_yaw(self, name: str) -> float:
        """Gripper yaw for grasping ``name``: across a box's narrow side (or its wide side if
        that fits), turned so the opened pads keep clear of neighbouring objects."""
        env = self.env
        kind = O.CATALOGUE[env.spec.objects[name]]
        if kind.shape == "box":
            narrow = env.object_yaw(name) + (math.pi / 2 if kind.half[0] > kind.half[1] else 0.0)
            cands = [narrow]
            if 2 * max(kind.half[0], kind.half[1]) < 2 * (FINGER_OPEN - 0.008):
                cands.append(narrow + math.pi / 2)
        else:
            cands = [0.0, math.pi / 2, math.pi / 4, -math.pi / 4]
        p = env.body_pos(name)[:2]
        others = [
            (env.body_pos(n)[:2], O.CATALOGUE[env.spec.objects[n]].footprint)
            for n in env.movables
            if n != name and float(np.linalg.norm(env.body_pos(n)[:2] - p)) < 0.2
        ]

        boxes = []
        for f in env.spec.fixtures:
            c, (hx, hy, _) = env.body_pos(f)[:2], O.FIXTURES[f].half
            boxes.append((c, hx, hy))

        def clearance(yaw: float) -> float:
            axis = np.array([math.cos(yaw), math.sin(yaw)])
            pads = (p + (FINGER_OPEN + 0.006) * axis, p - (FINGER_OPEN + 0.006) * axis)
            d = [float(np.linalg.norm(q - c)) - r for q in pads for c, r in others]
            d += [
                math.hypot(max(abs(q[0] - c[0]) - hx, 0.0), max(abs(q[1] - c[1]) - hy, 0.0))
                for q in pads
                for c, hx, hy in boxes
            ]
            return min(d, default=1.0)

        best = cands[0]
        if clearance(best) < 0.015:
            best = max(cands, key=clearance)
        return (best + math.pi / 2) % math.pi - math.pi / 2

    def _move_up(self, z: float, grip: float) -> _Move:
        env = self.env

        def target() -> tuple[np.ndarray, float]:
            p = env.tcp_pos()
            p[2] = max(p[2], z)
            return p, quat_yaw(env.tcp_quat())

        return _Move(target, grip)

    def _pick_place(self, obj: str, dest: str, op: str) -> list[object]:
        env = self.env
        off = self._grasp_offset(obj)
        z_empty, z_carry = self._travel_z(None), self._travel_z(obj)
        yaw = self._grasp_yaw(obj)

        def above_obj() -> tuple[np.ndarray, float]:
            p = env.body_pos(obj)
            return np.array([p[0], p[1], max(z_empty, z_carry)]), yaw

        def at_obj() -> tuple[np.ndarray, float]:
            p = env.body_pos(obj)
            return np.array([p[0], p[1], p[2] + off]), yaw

        chosen: list[np.ndarray] = []

        def dest_xy() -> np.ndarray:
            if not chosen:  # decided once per skill, when the carry starts
                chosen.append(self._free_spot(obj, dest, op))
            return chosen[0]

        def release_height() -> float:
            _, _, top = env.support_centre(dest)
            if op == "On":
                bottom = top + 0.008
            elif dest == "basket":
                bottom = O.BASKET_RIM + 0.006
            elif dest == "cabinet_drawer":
                bottom = O.DRAWER_WALL_TOP + 0.008
            else:  # a bowl
                bottom = top - 0.008 + O.CATALOGUE[env.spec.objects[dest]].height + 0.008
            held_off = off
            if env.held == obj:
                held_off = env.tcp_pos()[2] - env.bottom_z(obj)
            return bottom + held_off

        def above_dest() -> tuple[np.ndarray, float]:
            xy = dest_xy()
            return np.array([xy[0], xy[1], z_carry]), yaw

        def at_dest() -> tuple[np.ndarray, float]:
            xy = dest_xy()
            return np.array([xy[0], xy[1], release_height()]), yaw

        return [
            _Move(above_obj, -1.0),
            _Move(at_obj, -1.0, vmax=0.6),
            _Grip(1.0, 10, until=lambda: env.held == obj, required=True),
            self._move_up(z_carry, 1.0),
            _Move(above_dest, 1.0),
            _Move(at_dest, 1.0, vmax=0.5, tol=0.002),
            _Grip(-1.0, 4),
            self._move_up(z_empty, -1.0),
        ]

    def _free_spot(self, obj: str, dest: str, op: str) -> np.ndarray:
        """Where to put ``obj`` in/on ``dest``: the centre, or for the basket and the drawer the
        interior point farthest from what is already there."""
        env = self.env
        cx, cy, _ = env.support_centre(dest)
        if op != "In" or dest not in ("basket", "cabinet_drawer"):
            return np.array([cx, cy])
        hx, hy = O.BASKET_INNER if dest == "basket" else O.DRAWER_INNER
        r = O.CATALOGUE[env.spec.objects[obj]].footprint + 0.005
        ymax = cy + hy - r
        if dest == "cabinet_drawer":  # stay in front of the cabinet's top
            ymax = min(ymax, env.body_pos("cabinet")[1] - 0.09 - 0.05)
        xs = np.linspace(cx - max(hx - r, 0.0), cx + max(hx - r, 0.0), 5)
        ys = np.linspace(min(cy - max(hy - r, 0.0), ymax), ymax, 5)
        others = [
            env.body_pos(n)[:2]
            for n in env.movables
            if n != obj and env.over_region(n, dest, env.body_pos(n)[:2])
        ]
        best, best_d = np.array([cx, min(cy, ymax)]), -1.0
        for x in xs:
            for y in ys:
                p = np.array([x, y])
                dmin = min((float(np.linalg.norm(p - o)) for o in others), default=1.0)
                # prefer the centre among equally free spots
                score = min(dmin, 0.2) - 0.01 * float(np.linalg.norm(p - [cx, cy]))
                if score > best_d:
                    best, best_d = p, score
        return best

    def _drawer(self, opening: float) -> list[object]:
        env = self.env
        z_empty = self._travel_z(None)

        def handle(open_by: float | None) -> np.ndarray:
            cab = env.body_pos("cabinet")
            o = env.drawer_opening() if open_by is None else open_by
            return cab + np.array([O.HANDLE_POS[0], O.HANDLE_POS[1] - o, O.HANDLE_POS[2]])

        return [
            _Move(lambda: (handle(None) + [0, 0, z_empty - O.HANDLE_POS[2]], 0.0), -1.0),
            _Move(lambda: (handle(None), 0.0), -1.0, vmax=0.6),
            _Grip(1.0, 10, until=lambda: env.held == "cabinet_drawer", required=True),
            _Move(lambda: (handle(opening), 0.0), 1.0, vmax=0.4, tol=0.002),
            _Grip(-1.0, 3),
            self._move_up(z_empty, -1.0),
        ]

    def _knob(self, angle: float) -> list[object]:
        env = self.env
        z_empty = self._travel_z(None)

        def knob(z: float) -> tuple[np.ndarray, float]:
            p = env.body_pos("stove_knob")
            return np.array([p[0], p[1], z]), 0.0

        def twist() -> tuple[np.ndarray, float]:
            p = env.tcp_pos()
            yaw = quat_yaw(env.tcp_quat())
            return p, yaw + (angle - env.knob_angle())

        return [
            _Move(lambda: knob(z_empty), -1.0),
            _Move(lambda: knob(O.KNOB_TOP - 0.02), -1.0, vmax=0.6),
            _Grip(1.0, 10, until=lambda: env.held == "stove_knob", required=True),
            _Move(twist, 1.0),
            _Grip(-1.0, 3),
            self._move_up(z_empty, -1.0),
            _Move(lambda: (env.tcp_pos(), 0.0), -1.0),
        ]
