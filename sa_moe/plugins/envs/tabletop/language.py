"""A small BDDL-like goal language: an AND of On / In / Open / Close / TurnOn / TurnOff.

Goals are written the way LIBERO's BDDL files write them::

    (And (In black_bowl_1 cabinet_1_drawer) (Close cabinet_1_drawer))

and parsed into predicate objects whose ``holds(state)`` is checked every control step. A state is
anything that answers the few queries of :class:`SceneQueries` (the env does, from MuJoCo data).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Protocol

from sa_moe.errors import SaMoeError


class SceneQueries(Protocol):
    """What predicates ask of a scene (implemented by the tabletop env on its MuJoCo state)."""

    def is_on(self, obj: str, support: str) -> bool:
        """True when ``obj`` rests on ``support`` (and is not held)."""
        ...

    def is_in(self, obj: str, container: str) -> bool:
        """True when ``obj`` rests inside ``container`` (and is not held)."""
        ...

    def is_open(self, thing: str) -> bool:
        """True when the drawer ``thing`` is open."""
        ...

    def is_closed(self, thing: str) -> bool:
        """True when the drawer ``thing`` is shut."""
        ...

    def is_turned_on(self, thing: str) -> bool:
        """True when the stove ``thing`` is on."""
        ...

    def is_turned_off(self, thing: str) -> bool:
        """True when the stove ``thing`` is off."""
        ...


@dataclass(frozen=True)
class Predicate:
    """One atomic goal: ``op`` applied to ``args`` (object names of the scene)."""

    op: str
    args: tuple[str, ...]

    def holds(self, s: SceneQueries) -> bool:
        """Evaluate on a scene."""
        a = self.args
        if self.op == "On":
            return s.is_on(a[0], a[1])
        if self.op == "In":
            return s.is_in(a[0], a[1])
        if self.op == "Open":
            return s.is_open(a[0])
        if self.op == "Close":
            return s.is_closed(a[0])
        if self.op == "TurnOn":
            return s.is_turned_on(a[0])
        return s.is_turned_off(a[0])

    def __str__(self) -> str:
        return f"({self.op} {' '.join(self.args)})"


ARITY = {"On": 2, "In": 2, "Open": 1, "Close": 1, "TurnOn": 1, "TurnOff": 1}


@dataclass(frozen=True)
class Goal:
    """A conjunction of predicates; order is the order a scripted expert achieves them in."""

    terms: tuple[Predicate, ...]

    def holds(self, s: SceneQueries) -> bool:
        """True when every term holds."""
        return all(t.holds(s) for t in self.terms)

    def progress(self, s: SceneQueries) -> list[bool]:
        """Per-term truth values (for progress facts)."""
        return [t.holds(s) for t in self.terms]

    def objects(self) -> set[str]:
        """Every object name the goal mentions."""
        return {a for t in self.terms for a in t.args}

    def __str__(self) -> str:
        return f"(And {' '.join(str(t) for t in self.terms)})"


class GoalSyntaxError(SaMoeError, ValueError):
    """A goal string that is not ``(And (Op arg ...) ...)`` over the known predicates."""


_TOKEN = re.compile(r"\(|\)|[^\s()]+")


def parse_goal(text: str) -> Goal:
    """Parse ``"(And (On a b) (Close c))"`` (or a single ``"(On a b)"``) into a :class:`Goal`."""
    tokens = _TOKEN.findall(text)
    pos = 0

    def expr() -> list:
        nonlocal pos
        if pos >= len(tokens) or tokens[pos] != "(":
            raise GoalSyntaxError(f"goal {text!r}: expected '(' at token {pos}")
        pos += 1
        out: list = []
        while pos < len(tokens) and tokens[pos] != ")":
            if tokens[pos] == "(":
                out.append(expr())
            else:
                out.append(tokens[pos])
                pos += 1
        if pos >= len(tokens):
            raise GoalSyntaxError(f"goal {text!r}: unbalanced parentheses")
        pos += 1
        return out

    tree = expr()
    if pos != len(tokens):
        raise GoalSyntaxError(f"goal {text!r}: trailing tokens after the goal")
    items = tree[1:] if tree and tree[0] == "And" else [tree]
    terms = []
    for it in items:
        if not isinstance(it, list) or not it or not isinstance(it[0], str):
            raise GoalSyntaxError(f"goal {text!r}: each term must be (Op arg ...), got {it!r}")
        op, args = it[0], it[1:]
        if op not in ARITY:
            raise GoalSyntaxError(
                f"goal {text!r}: unknown predicate {op!r}; known: {', '.join(ARITY)}"
            )
        if len(args) != ARITY[op] or not all(isinstance(a, str) for a in args):
            raise GoalSyntaxError(
                f"goal {text!r}: {op} takes {ARITY[op]} object name(s), got {args!r}"
            )
        terms.append(Predicate(op, tuple(args)))
    if not terms:
        raise GoalSyntaxError(f"goal {text!r}: empty conjunction")
    return Goal(tuple(terms))
