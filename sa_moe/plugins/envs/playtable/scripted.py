"""Scripted experts for every play-table task: waypoint state machines over privileged state.

An expert plans from the state at the start of a (sub)task: first a *prelude* that leaves
whatever the previous subtask left (back out of the cabinet, up from the drawer, put down a block
the task does not need), then the task's waypoints. Actions track the env's commanded TCP target,
so a waypoint is reached exactly and paths are straight lines; a waypoint completes when the
actual TCP is within tolerance, or when the gripper is blocked (pressing a limit), or after its
step budget. Planning waits until the blocks are at rest, and a plan that runs out without
success is re-planned from the new state (closed loop, at most 3 times per task).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet as p

from ..base import EnvError
from . import scene as S

#: the env these functions drive (not imported: the env imports this module)
PlayTableEnv = Any

OPEN, CLOSE = 1.0, -1.0
SAFE_Z = 0.15  # carrying height over the table
PUSH_Z = 0.035  # TCP height when pushing (fingertips 2 cm above the table)
IN_CABINET_Y = 0.16


@dataclass
class Waypoint:
    """Go to ``pos`` [3] with TCP yaw ``yaw`` and gripper command ``grip``; hold ``wait`` steps."""

    pos: np.ndarray
    yaw: float
    grip: float
    tol: float = 0.005
    wait: int = 0
    budget: int = 90
    speed: float = 1.0


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def grasp_yaw(block_yaw: float, prefer: float) -> float:
    """TCP yaw aligning the fingers with the block's faces, nearest to ``prefer``."""
    cands = [_wrap(block_yaw + k * math.pi / 2) for k in range(4)]
    return min(cands, key=lambda c: abs(_wrap(c - prefer)))


class ScriptedDemonstrator:
    """Policy ``obs -> action [7]`` for ``env``'s current task; re-plans when the task changes."""

    def __init__(self, env: PlayTableEnv, action_repeat: int = 1) -> None:
        if action_repeat < 1:
            raise EnvError(f"playtable expert: action_repeat must be >= 1, got {action_repeat}")
        self.env = env
        self.repeat = action_repeat
        self._serial: int | None = None
        self._plan: list[Waypoint] = []
        self._i = 0
        self._t = 0
        self._still = 0
        self._last = np.zeros(3)
        self._waited = 0
        self._replans = 0

    def reset(self) -> None:
        """Forget the plan (the next call re-plans)."""
        self._serial = None

    @property
    def done(self) -> bool:
        """Whether every waypoint of the current plan has been reached."""
        return self._serial is not None and self._i >= len(self._plan)

    def __call__(self, obs: Any) -> np.ndarray:
        """Next action [7] (the observation is not needed: the expert reads privileged state)."""
        env = self.env
        if self._serial != env._task_serial:
            if not _settled(env) and self._waited < 30:  # plan on where things come to rest
                self._waited += 1
                return self._action(
                    Waypoint(env._target_pos.copy(), float(env._target_rpy[2]), env._grip)
                )
            self._waited, self._replans = 0, 0
            self._plan = plan(env)
            self._serial, self._i, self._t, self._still = env._task_serial, 0, 0, 0
            self._last = env.tcp_pos()
        if self._i >= len(self._plan) and self._replans < 3 and not env.success() and _settled(env):
            # closed loop: a plan that ran out without success is re-planned from the new state
            self._replans += 1
            try:
                self._plan, self._i, self._t, self._still = plan(env), 0, 0, 0
            except EnvError:  # nothing sensible left to try (e.g. the block fell off the table)
                pass
        tcp = env.tcp_pos()
        while self._i < len(self._plan) and self._reached(self._plan[self._i], tcp):
            self._i, self._t, self._still = self._i + 1, 0, 0
        self._still = self._still + 1 if np.linalg.norm(tcp - self._last) < 2e-4 else 0
        self._last = tcp
        self._t += 1
        if self._i >= len(self._plan):
            wp = (
                self._plan[-1]
                if self._plan
                else Waypoint(env._target_pos.copy(), env._target_rpy[2], env._grip)
            )
            return self._action(Waypoint(env._target_pos.copy(), wp.yaw, wp.grip))
        return self._action(self._plan[self._i])

    def _reached(self, wp: Waypoint, tcp: np.ndarray) -> bool:
        env = self.env
        if self._t > wp.budget:
            return True
        if self._t < wp.wait:
            return False
        target_ok = (
            np.linalg.norm(wp.pos - env._target_pos) < 1e-6
            and abs(_wrap(wp.yaw - env._target_rpy[2])) < 1e-3
        )
        if not target_ok:
            return False
        return np.linalg.norm(wp.pos - tcp) < wp.tol or (self._still >= 4 and self._t > 3)

    def _action(self, wp: Waypoint) -> np.ndarray:
        env = self.env
        a = np.zeros(7)
        k = self.repeat  # the action is held k control steps: ask for 1/k of the way each
        move = (wp.pos - env._target_pos) / (0.02 * k)
        peak = np.abs(move).max()
        a[:3] = move * (wp.speed / peak) if peak > wp.speed else move  # straight lines
        a[3] = np.clip(_wrap(math.pi - env._target_rpy[0]) / (0.05 * k), -1, 1)
        a[4] = np.clip(-env._target_rpy[1] / (0.05 * k), -1, 1)
        a[5] = np.clip(_wrap(wp.yaw - env._target_rpy[2]) / (0.05 * k), -1, 1)
        a[6] = wp.grip
        return a


def _settled(env: PlayTableEnv) -> bool:
    """Whether every block is at rest (a block just pushed into the drawer may still slide)."""
    for uid in env.ids.blocks.values():
        lin, ang = p.getBaseVelocity(uid, physicsClientId=env._client)
        if np.linalg.norm(lin) > 0.01 or np.linalg.norm(ang) > 0.1:
            return False
    return True


# -------------------------------------------------------------------------------------- planning
def _wp(x: float, y: float, z: float, yaw: float, grip: float, **kw: Any) -> Waypoint:
    return Waypoint(np.array([x, y, z], dtype=np.float64), yaw, grip, **kw)


class _Planner:
    def __init__(self, env: PlayTableEnv) -> None:
        self.env = env
        self.pos = env._target_pos.copy()
        self.yaw = float(env._target_rpy[2])
        self.grip = env._grip
        self.wps: list[Waypoint] = []
        self.grasp_dz = 0.0  # TCP height above the block centre at the last planned grasp

    def go(
        self,
        x: float,
        y: float,
        z: float,
        yaw: float | None = None,
        grip: float | None = None,
        **kw: Any,
    ) -> None:
        self.yaw = self.yaw if yaw is None else yaw
        self.grip = self.grip if grip is None else grip
        self.pos = np.array([x, y, z])
        self.wps.append(_wp(x, y, z, self.yaw, self.grip, **kw))

    def gripper(self, grip: float, wait: int = 12) -> None:
        self.go(*self.pos, grip=grip, wait=wait, budget=wait + 20)

    def up(self, z: float = SAFE_Z) -> None:
        self.go(self.pos[0], self.pos[1], max(z, self.pos[2]))

    # --- state helpers
    def held(self) -> str | None:
        env = self.env
        for b, uid in env.ids.blocks.items():
            if env.ids.gripper in {c[0] for c in env.contacts(uid)} and env._grip < 0:
                return b
        return None

    def block(self, b: str) -> tuple[np.ndarray, float]:
        pos, orn = self.env.block_pose(b)
        return pos, S.yaw_of(orn)

    def free_table_spot(self, avoid: str | None, near: np.ndarray) -> np.ndarray:
        """The spot of the table area nearest ``near`` clear of the other table blocks' lanes."""
        tid = self.env.ids.table
        others = [
            self.block(o)[0][:2]
            for o in S.BLOCKS
            if o != avoid and (tid, -1) in self.env.contacts(self.env.ids.blocks[o])
        ]
        xs = np.linspace(S.BLOCK_AREA_X[0], S.BLOCK_AREA_X[1], 9)
        ys = np.linspace(S.BLOCK_AREA_Y[0], S.BLOCK_AREA_Y[1], 5)
        spots = [
            np.array([x, y])
            for x in xs
            for y in ys
            if all(S.spot_clear(np.array([x, y]), o) for o in others)
        ]
        if not spots:
            raise EnvError("playtable expert: no free spot on the table to put a block down")
        return min(spots, key=lambda xy: float(np.linalg.norm(xy - near[:2])))

    def beside_spot(self, b: str) -> np.ndarray | None:
        """A table spot 1 cm beside the block under held block ``b`` (face to face), clear of the
        other blocks; None when nothing lies under ``b``."""
        pos = self.block(b)[0]
        under = [
            o for o in S.BLOCKS if o != b and np.linalg.norm(self.block(o)[0][:2] - pos[:2]) < 0.04
        ]
        if not under:
            return None
        opos, oyaw = self.block(under[0])
        d = S.BLOCK_HALF[under[0]][0] + S.BLOCK_HALF[b][0] + 0.01
        others = [self.block(o)[0][:2] for o in S.BLOCKS if o not in (b, under[0])]
        sides = [oyaw + k * math.pi / 2 for k in range(4)]
        spots = [opos[:2] + d * np.array([math.cos(a), math.sin(a)]) for a in sides]
        for xy in sorted(spots, key=lambda xy: float(np.linalg.norm(xy - pos[:2]))):
            inside = (
                S.BLOCK_AREA_X[0] - 0.05 <= xy[0] <= S.BLOCK_AREA_X[1] + 0.05
                and S.BLOCK_AREA_Y[0] - 0.04 <= xy[1] <= S.BLOCK_AREA_Y[1] + 0.02
            )
            if inside and all(np.linalg.norm(xy - o) >= 0.078 for o in others):
                return xy
        return None

    def near_spot(self, b: str, at: np.ndarray) -> np.ndarray:
        """The table spot nearest ``at`` at least 7.8 cm from the other blocks (two blocks turned
        45 degrees touch at 7.4 cm)."""
        others = [self.block(o)[0][:2] for o in S.BLOCKS if o != b]
        best = None
        for r in (0.0, 0.078, 0.082, 0.09, 0.11):
            for k in range(16):
                a = 2 * math.pi * k / 16
                xy = np.asarray(at[:2]) + r * np.array([math.cos(a), math.sin(a)])
                inside = (
                    S.BLOCK_AREA_X[0] - 0.05 <= xy[0] <= S.BLOCK_AREA_X[1] + 0.05
                    and S.BLOCK_AREA_Y[0] - 0.04 <= xy[1] <= S.BLOCK_AREA_Y[1] + 0.02
                )
                if inside and all(np.linalg.norm(xy - o) >= 0.078 for o in others):
                    best = xy
                    break
            if best is not None:
                return best
        return self.free_table_spot(b, np.asarray(at))

    # --- primitives
    def prelude(self, keep: str | None) -> None:
        """Leave the previous subtask's pose; put down a held block unless it is ``keep``-able."""
        tcp = self.env.tcp_pos()
        self.pos = self.env._target_pos.copy()
        if tcp[1] > IN_CABINET_Y and tcp[2] < S.CAB_TOP + 0.03:
            self.go(tcp[0], 0.10, tcp[2])
        held = self.held()
        if held is not None and keep != "held":
            touching = {c[0] for c in self.env.contacts(self.env.ids.blocks[held])} - {
                self.env.ids.gripper
            }
            if touching:  # resting on something (e.g. after a rotation): just let go
                self.gripper(OPEN, wait=10)
            else:
                self.up()
                spot = self.free_table_spot(held, self.pos)
                self.put_down(held, spot[0], spot[1], S.BLOCK_HALF[held][2])
        self.up()

    def grasp(self, b: str, prefer: float) -> tuple[np.ndarray, float, float]:
        """Block centre [3], the TCP yaw closing the fingers across its narrowest horizontal side
        (nearest ``prefer``), and its vertical half extent; works for a block lying on a side."""
        pos, orn = self.env.block_pose(b)
        rot = np.asarray(p.getMatrixFromQuaternion(orn.tolist())).reshape(3, 3)
        half = np.asarray(S.BLOCK_HALF[b])
        up = int(np.argmax(np.abs(rot[2])))
        side = [i for i in range(3) if i != up]
        narrow = min(side, key=lambda i: half[i])
        axis = rot[:, narrow]
        yaw = math.atan2(axis[0], -axis[1])  # the fingers close along (sin yaw, -cos yaw)
        # either horizontal side fits between the open fingers (8 cm) for every block: then any
        # multiple of 90 degrees grasps; only a side too wide for the fingers rules its yaw out
        step = math.pi / 2 if 2 * max(half[side]) <= 0.065 else math.pi
        cands = [_wrap(yaw + k * step) for k in range(int(round(2 * math.pi / step)))]

        # the fingers are symmetric: yaw and yaw + pi grasp alike, so take the candidate nearest
        # ``prefer`` modulo pi, and of two such the one nearest the current yaw (least turning)
        def cost(c: float) -> tuple[float, float]:
            off = min(abs(_wrap(c - prefer)), abs(_wrap(c - prefer - math.pi)))
            return round(off, 3), abs(_wrap(c - self.yaw))

        return pos, min(cands, key=cost), float(half[up])

    def pick(self, b: str, lift: float, where: str = "top") -> None:
        if where == "cabinet":
            pos, yaw, hz = self.grasp(b, math.pi / 2)
            z = pos[2]
            # slide in along the finger plates (not straight along y) so a skewed block is not hit
            u = np.array([math.cos(yaw), math.sin(yaw)])
            u = u if u[1] > 0 else -u
            entry = pos[:2] - u * (pos[1] - 0.10) / u[1]
            self.go(entry[0], 0.10, max(self.pos[2], SAFE_Z), yaw=yaw, grip=OPEN)
            self.go(entry[0], 0.10, z + 0.004)
            self.go(pos[0], pos[1], z + 0.004, tol=0.004)
            self.go(pos[0], pos[1], z, tol=0.003)
            self.gripper(CLOSE)
            self.go(pos[0], pos[1], z + lift, speed=0.5)
            self.go(entry[0], 0.10, z + lift)
            return
        pos, yaw, hz = self.grasp(b, math.pi / 2 if where == "drawer" else 0.0)
        grasp_z = pos[2] + max(0.0, hz - 0.02) * 0.5
        self.grasp_dz = grasp_z - pos[2]
        high = max(pos[2] + hz + 0.08, self.pos[2] if where != "drawer" else 0.1)
        self.go(pos[0], pos[1], high, yaw=yaw, grip=OPEN)
        self.go(pos[0], pos[1], grasp_z + 0.03)
        self.go(pos[0], pos[1], grasp_z, tol=0.003, speed=0.5)
        self.gripper(CLOSE)
        self.go(pos[0], pos[1], pos[2] + lift, speed=0.6)

    def put_down(
        self,
        b: str,
        x: float,
        y: float,
        z_center: float,
        block_yaw: float | None = None,
        tcp_yaw: float | None = None,
    ) -> None:
        """Carry the held block ``b`` over (x, y) and release it with its centre at ``z_center``,
        turned to ``block_yaw`` (mod 90 degrees) or with the TCP at ``tcp_yaw``."""
        bpos, byaw = self.block(b)
        dz = bpos[2] - self.env.tcp_pos()[2]
        yaw = tcp_yaw
        if block_yaw is not None:
            yaw = _wrap(self.yaw + _wrap(grasp_yaw(block_yaw, byaw) - byaw))
        self.up()
        self.go(x, y, self.pos[2], yaw=yaw)
        self.go(x, y, z_center - dz + 0.02)
        self.go(x, y, z_center - dz + 0.006, tol=0.003, speed=0.4)
        self.gripper(OPEN, wait=10)
        self.go(x, y, self.pos[2] + 0.06)

    def push(
        self, b: str, axis: int, dist: float, flick: bool = False, at: np.ndarray | None = None
    ) -> None:
        """Push block ``b`` along world ``axis`` (0: x, 1: y) by ``dist`` of contact travel, with
        the closed fingers' flat side squared to a block face. With ``flick`` the push runs at full
        speed from a run-up and stops short: the block slides on free of the fingers, so the next
        subtask starts with the robot not touching it. ``at``: where the block will be by then
        (planned after an earlier push), else where it is now."""
        pos, byaw = self.block(b)
        pos = pos if at is None else np.asarray(at, dtype=np.float64)
        yaw = grasp_yaw(byaw, math.pi / 2 if axis == 0 else 0.0)  # fingers' 4 cm across the push
        skew = _wrap(yaw - (math.pi / 2 if axis == 0 else 0.0))
        runup = 0.03 if flick else 0.012  # short run-up: the palm stays clear of the door
        reach = (S.BLOCK_HALF[b][0] + 0.01) / math.cos(skew) + runup
        start = pos.copy()
        start[axis] -= math.copysign(reach, dist)
        end = start.copy()
        end[axis] += math.copysign(runup + abs(dist), dist)
        self.up()
        self.go(start[0], start[1], SAFE_Z, yaw=yaw, grip=CLOSE)
        self.go(start[0], start[1], PUSH_Z, tol=0.004)
        self.go(end[0], end[1], PUSH_Z, speed=1.0 if flick else 0.5, tol=0.006)
        if flick:  # back off before lifting so the fingers do not drag the block
            back = end.copy()
            back[axis] -= math.copysign(0.03, dist)
            self.go(back[0], back[1], PUSH_Z, tol=0.006)
        self.up()

    def slide_door(self, q: float, q_end: float) -> None:
        """Push the sliding door's knob from joint value ``q`` to ``q_end`` (closed fingers)."""
        knob_x = (S.CAB_X[1] - 0.02) / 2 - q
        left = q_end > q
        y, z = S.DOOR_Y - 0.027, S.KNOB_Z
        start = knob_x + (0.035 if left else -0.035)
        end = start - (q_end - q)
        self.up(0.3)
        self.go(start, y, 0.3, yaw=math.pi / 2, grip=CLOSE)
        self.go(start, y, z, tol=0.004)
        self.go(end, y, z, speed=0.6, budget=120)
        self.go(end, y - 0.06, z)
        self.up()

    def open_slider_side(self, side: int) -> None:
        """Make sure the cabinet half on ``side`` (-1 left, +1 right) is fully uncovered."""
        q = self.env.joint("base__slide")
        if side < 0 and q > S.SLIDER_RIGHT + 0.02:
            self.slide_door(q, S.SLIDER_RIGHT - 0.03)
        elif side > 0 and q < S.SLIDER_LEFT - 0.02:
            self.slide_door(q, S.SLIDER_LEFT + 0.03)

    def pull_drawer(self, q: float, q_end: float) -> None:
        """Hook the closed fingers behind the handle bar and pull the drawer to ``q_end``."""
        face = S.TABLE_Y[0] - q
        z = S.HANDLE_Z + 0.004
        y0 = face - S.HANDLE_GAP / 2
        self.up()
        self.go(0.0, y0, SAFE_Z, yaw=math.pi / 2, grip=CLOSE)
        self.go(0.0, y0, z, tol=0.004, speed=0.6)
        self.go(0.0, y0 - (q_end - q) - 0.01, z, speed=0.5, budget=120)
        self.go(*self.pos[:2], SAFE_Z)

    def push_drawer(self, q: float) -> None:
        """Push the handle bar until the drawer is closed."""
        face = S.TABLE_Y[0] - q
        z = S.HANDLE_Z + 0.004
        y0 = face - S.HANDLE_GAP - 0.012 - 0.025
        self.up()
        self.go(0.0, y0, SAFE_Z, yaw=math.pi / 2, grip=CLOSE)
        self.go(0.0, y0, z, tol=0.004, speed=0.6)
        self.go(0.0, S.TABLE_Y[0] - S.HANDLE_GAP - 0.012 - 0.015, z, speed=0.6, budget=120)
        self.go(0.0, self.pos[1] - 0.05, z)
        self.up()


def plan(env: PlayTableEnv) -> list[Waypoint]:
    """Waypoints solving ``env.task`` from the current physical state."""
    task = env.task
    if task is None:
        raise EnvError("playtable expert: no task set; call env.reset() or env.set_task(name)")
    pl = _Planner(env)
    parts = task.split("_")
    held = pl.held()
    # a rotation may start with its block still in the fingers (e.g. right after unstacking it)
    in_hand = task.startswith("rotate_") and held == parts[1]
    needs_held = task in ("place_in_slider", "place_in_drawer", "stack_block") or in_hand
    pl.prelude("held" if needs_held else None)
    if in_hand:
        b, side = parts[1], parts[3]
        turn = math.pi / 2 if side == "left" else -math.pi / 2
        pl.go(*pl.pos, yaw=_wrap(pl.yaw + turn), tol=0.004, budget=80)
        # set it down close by: CALVIN's oracle allows 10 cm of travel (height included) for a
        # rotation, so beside the block it came off, squared to it, 1 cm apart
        beside = pl.beside_spot(b)
        spot = beside if beside is not None else pl.near_spot(b, pl.block(b)[0])
        bpos, tcp = pl.block(b)[0], env.tcp_pos()
        dz = bpos[2] - tcp[2]
        c, s_ = math.cos(turn), math.sin(turn)  # the block's offset from the TCP turns with it
        rel = bpos[:2] - tcp[:2]
        spot = spot - np.array([c * rel[0] - s_ * rel[1], s_ * rel[0] + c * rel[1]])
        hz = S.BLOCK_HALF[b][2]
        pl.go(spot[0], spot[1], pl.pos[2])
        pl.go(spot[0], spot[1], hz - dz + 0.006, tol=0.003, speed=0.4)
        pl.gripper(OPEN, wait=10)
        pl.up()
    elif task.startswith("rotate_"):
        b, side = parts[1], parts[3]
        pos, _ = pl.block(b)
        pl.pick(b, 0.02)
        turn = math.pi / 2 if side == "left" else -math.pi / 2
        pl.go(*pl.pos, yaw=_wrap(pl.yaw + turn), tol=0.004, budget=80)
        # release 4 mm above the table: the block lands free of the fingers
        pl.go(pos[0], pos[1], pos[2] + pl.grasp_dz + 0.006, tol=0.003, speed=0.4)
        pl.gripper(OPEN, wait=10)
        pl.up()
    elif task.startswith("push_") and task != "push_into_drawer":
        b, side = parts[1], parts[3]
        pl.push(b, 0, 0.075 if side == "right" else -0.075, flick=True)
    elif task in ("move_slider_left", "move_slider_right"):
        q = env.joint("base__slide")
        left = task == "move_slider_left"
        pl.slide_door(q, S.SLIDER_LIMIT + 0.03 if left else -0.03)
    elif task == "open_drawer":
        pl.pull_drawer(env.joint("base__drawer"), S.DRAWER_OPEN + 0.02)
    elif task == "close_drawer":
        pl.push_drawer(env.joint("base__drawer"))
    elif task.startswith("lift_"):
        b, where = parts[1], parts[3]
        if where == "slider":
            pl.open_slider_side(-1 if pl.block(b)[0][0] < 0 else 1)
            pl.pick(b, 0.045, "cabinet")
        else:
            pl.pick(b, 0.10, "drawer" if where == "drawer" else "top")
            pl.up()
    elif task == "place_in_slider":
        b = pl.held()
        if b is None:
            raise EnvError("playtable expert: place_in_slider needs a grasped block")
        q = env.joint("base__slide")
        inner = S.CAB_X[1] - 0.02
        lo, hi = max((-inner, -q), (inner - q, inner), key=lambda r: r[1] - r[0])  # wider opening
        lo, hi = lo + 0.08, hi - 0.075  # the palm spans +-6 cm across the fingers
        xs = np.linspace(lo, hi, 5) if hi > lo else [(lo + hi) / 2]
        shelf = [pl.block(o)[0][0] for o in S.BLOCKS if o != b and pl.block(o)[0][1] > S.CAB_Y[0]]
        x = float(max(xs, key=lambda x: min([abs(x - o) for o in shelf] + [1.0])))
        bpos, _ = pl.block(b)
        dz = bpos[2] - env.tcp_pos()[2]
        # fingers square to the cabinet (the block turns with them): the open fingers then slide
        # out along y without sweeping the block, and a later pick finds it square too
        yaw = math.pi / 2 if abs(_wrap(pl.yaw - math.pi / 2)) <= math.pi / 2 else -math.pi / 2
        zc = S.PLANK_TOP + S.BLOCK_HALF[b][2]
        pl.up()
        pl.go(x, 0.10, pl.pos[2], yaw=yaw)
        pl.go(x, 0.10, zc - dz + 0.012)
        pl.go(x, 0.29, zc - dz + 0.012, tol=0.004)
        pl.go(x, 0.29, zc - dz + 0.005, tol=0.003, speed=0.4)
        pl.gripper(OPEN, wait=10)
        pl.go(x, 0.10, pl.pos[2])
        pl.up()
    elif task == "place_in_drawer":
        b = pl.held()
        if b is None:
            raise EnvError("playtable expert: place_in_drawer needs a grasped block")
        q = env.joint("base__drawer")
        inside = [pl.block(o)[0][0] for o in S.BLOCKS if o != b and pl.block(o)[0][2] < 0]
        x = max((-0.12, 0.0, 0.12), key=lambda x: min([abs(x - o) for o in inside] + [1.0]))
        yaw = grasp_yaw(pl.yaw, math.pi / 2)
        pl.put_down(
            b, x, S.TABLE_Y[0] - q / 2 + 0.006, S.DRAWER_FLOOR_Z + S.BLOCK_HALF[b][2], tcp_yaw=yaw
        )
        pl.up()
    elif task == "stack_block":
        b = pl.held()
        if b is None:
            raise EnvError("playtable expert: stack_block needs a grasped block")
        tid = env.ids.table
        base = [o for o in S.BLOCKS if o != b and (tid, -1) in env.contacts(env.ids.blocks[o])]
        if not base:
            raise EnvError("playtable expert: stack_block needs another block on the table")
        o = min(base, key=lambda o: np.linalg.norm(pl.block(o)[0][:2] - env.tcp_pos()[:2]))
        opos, oyaw = pl.block(o)
        pl.put_down(
            b, opos[0], opos[1], opos[2] + S.BLOCK_HALF[o][2] + S.BLOCK_HALF[b][2], block_yaw=oyaw
        )
        pl.up()
    elif task == "unstack_block":
        uids = {u: n for n, u in env.ids.blocks.items()}
        top = next(
            (
                n
                for n, u in env.ids.blocks.items()
                if {c[0] for c in env.contacts(u)} and {c[0] for c in env.contacts(u)} <= set(uids)
            ),
            None,
        )
        if top is None:
            raise EnvError("playtable expert: unstack_block needs a stacked block")
        pl.pick(top, 0.08)
        pl.up()
        spot = pl.free_table_spot(top, pl.pos)
        pl.put_down(top, spot[0], spot[1], S.BLOCK_HALF[top][2])
        pl.up()
    elif task in ("turn_on_lightbulb", "turn_off_lightbulb"):
        q = env.joint("base__switch")
        knob_y = S.SWITCH_XY[1] + q
        on = task == "turn_on_lightbulb"
        d = 0.0125 + 0.01 + 0.012
        y0 = knob_y - d if on else knob_y + d
        y1 = S.SWITCH_XY[1] + (S.SWITCH_LIMIT + 0.01 - d if on else -0.01 + d)
        pl.up()
        pl.go(S.SWITCH_XY[0], y0, SAFE_Z, yaw=0.0, grip=CLOSE)
        pl.go(S.SWITCH_XY[0], y0, 0.03, tol=0.004)
        pl.go(S.SWITCH_XY[0], y1, 0.03, speed=0.5, budget=60)
        pl.up()
    elif task in ("turn_on_led", "turn_off_led"):
        pl.up()
        pl.go(S.BUTTON_XY[0], S.BUTTON_XY[1], SAFE_Z, yaw=0.0, grip=CLOSE)
        pl.go(S.BUTTON_XY[0], S.BUTTON_XY[1], S.BUTTON_TOP + 0.02, tol=0.004)
        pl.go(
            S.BUTTON_XY[0],
            S.BUTTON_XY[1],
            S.BUTTON_TOP + 0.015 - S.BUTTON_LIMIT - 0.01,
            speed=0.3,
            budget=40,
        )
        pl.go(S.BUTTON_XY[0], S.BUTTON_XY[1], SAFE_Z)
    elif task == "push_into_drawer":
        tid = env.ids.table
        cands = [b for b in S.BLOCKS if (tid, -1) in env.contacts(env.ids.blocks[b])]
        if not cands:
            raise EnvError("playtable expert: push_into_drawer needs a block lying on the table")
        b = cands[0]
        if env.joint("base__drawer") < S.DRAWER_OPEN - 0.03:  # open it fully first
            pl.pull_drawer(env.joint("base__drawer"), S.DRAWER_OPEN + 0.02)
        pos, byaw = pl.block(b)
        lim = 0.15
        if abs(pos[0]) > lim:  # first slide it sideways over the drawer; re-plan from there
            pl.push(b, 0, math.copysign(abs(pos[0]) - 0.08, -pos[0]))
            return pl.wps
        # slide it off the front edge: its centre ends 6 cm past the edge, over the open drawer
        pl.push(b, 1, -(pos[1] - S.TABLE_Y[0] + 0.06), at=pos)
    else:
        raise EnvError(f"playtable expert: no expert for task {task!r}")
    return pl.wps
