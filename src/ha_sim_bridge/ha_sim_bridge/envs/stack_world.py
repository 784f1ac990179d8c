"""The discrete world behind block-stack (paper App. D): stacks, legal moves, goals, A* search.

A configuration is a tuple of columns, each a tuple of object indices from the bottom up. A
*move* ``(d, q)`` takes the top object of column ``d`` and puts it on top of column ``q``
(``d != q``, column ``q`` below ``max_height``): only tops can be picked, and a placed block
always falls onto the top of its stack (the paper's pre- and postconditions).

A goal is a :class:`StackGoal`: for every column, which object each level must hold. In the
*partial* setting only some objects are constrained; a level under a constrained object whose
goal occupant is unconstrained becomes :data:`ANY` (some unconstrained object must be there as
support, it does not matter which).

:func:`plan` is A* with :func:`must_move` as heuristic, which is admissible and consistent, so
the plans it returns are the shortest (``weight == 1``).
"""
from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from ha_msgs_py.errors import UsageError

__all__ = ["ANY", "Move", "Stacks", "StackGoal", "PlanBudgetExceeded", "random_stacks",
           "legal_moves",
           "random_move", "apply_move", "fixed_prefix", "must_move", "is_solved", "plan"]

#: a goal level that any unconstrained object may fill (it only supports the ones above)
ANY = -1

Stacks = tuple[tuple[int, ...], ...]
Move = tuple[int, int]


class PlanBudgetExceeded(RuntimeError):
    """A* expanded ``budget`` configurations without reaching the goal."""


@dataclass(frozen=True)
class StackGoal:
    """What the goal asks of every column.

    Attributes:
        levels: per column, the required occupant of each level from the bottom: an object
            index or :data:`ANY`; levels above the last entry are unconstrained.
        constrained: per object, whether it has a goal.
    """

    levels: tuple[tuple[int, ...], ...]
    constrained: tuple[bool, ...]

    @classmethod
    def from_stacks(cls, goal: Stacks, constrained: np.ndarray) -> "StackGoal":
        """The requirement of reaching ``goal`` for the ``constrained`` [N] bool objects."""
        cons = tuple(bool(c) for c in constrained)
        levels = []
        for col in goal:
            top = max((lv for lv, obj in enumerate(col) if cons[obj]), default=-1)
            levels.append(tuple(obj if cons[obj] else ANY for obj in col[: top + 1]))
        return cls(tuple(levels), cons)


def random_stacks(n: int, columns: int, max_height: int, rng: np.random.Generator) -> Stacks:
    """Objects 0..n-1 in random order, each dropped on a random non-full column."""
    if n > columns * max_height:
        raise UsageError(f"{n} objects do not fit in {columns} columns of height {max_height}")
    cols: list[list[int]] = [[] for _ in range(columns)]
    for obj in rng.permutation(n):
        free = [c for c in range(columns) if len(cols[c]) < max_height]
        cols[int(rng.choice(free))].append(int(obj))
    return tuple(tuple(c) for c in cols)


def legal_moves(stacks: Stacks, max_height: int) -> Iterator[Move]:
    """Every (from column, to column) whose top may go onto the other column."""
    for d, src in enumerate(stacks):
        if src:
            for q, dst in enumerate(stacks):
                if q != d and len(dst) < max_height:
                    yield d, q


def random_move(stacks: Stacks, max_height: int, rng: np.random.Generator) -> Move:
    """A uniform movable top, then a uniform destination column for it."""
    moves = list(legal_moves(stacks, max_height))
    if not moves:
        raise UsageError("no legal move: every column is full")
    sources = sorted({d for d, _ in moves})
    d = sources[int(rng.integers(len(sources)))]
    dests = [q for dd, q in moves if dd == d]
    return d, dests[int(rng.integers(len(dests)))]


def apply_move(stacks: Stacks, move: Move) -> Stacks:
    d, q = move
    out = list(stacks)
    out[q] = stacks[q] + (stacks[d][-1],)
    out[d] = stacks[d][:-1]
    return tuple(out)


def fixed_prefix(col: tuple[int, ...], need: tuple[int, ...],
                 constrained: tuple[bool, ...]) -> int:
    """How many bottom levels of ``col`` already hold what ``need`` asks (and never have to
    move)."""
    p = 0
    while p < len(col) and p < len(need):
        ok = col[p] == need[p] if need[p] != ANY else not constrained[col[p]]
        if not ok:
            break
        p += 1
    return p


def must_move(stacks: Stacks, goal: StackGoal) -> int:
    """Objects that have to move at least once: a lower bound on the plan length.

    In a column whose goal levels are not all filled, everything above the fixed prefix must
    go; in a finished column, the lowest constrained object above the goal levels (it belongs
    elsewhere) and everything on it must go. One move changes this count by at most one, so
    it is a consistent A* heuristic.
    """
    count = 0
    for col, need in zip(stacks, goal.levels):
        p = fixed_prefix(col, need, goal.constrained)
        if p < len(need):
            count += len(col) - p
            continue
        stray = next((lv for lv in range(p, len(col)) if goal.constrained[col[lv]]), None)
        if stray is not None:
            count += len(col) - stray
    return count


def is_solved(stacks: Stacks, goal: StackGoal) -> bool:
    return must_move(stacks, goal) == 0


def plan(stacks: Stacks, goal: StackGoal, max_height: int, budget: int = 20000,
         weight: float = 1.0) -> list[Move]:
    """Moves from ``stacks`` to a configuration meeting ``goal``: A* on f = g + weight * h.

    ``weight == 1`` gives a shortest plan; a larger weight trades optimality for speed.
    Raises :class:`PlanBudgetExceeded` after ``budget`` expansions.
    """
    start = tuple(tuple(c) for c in stacks)
    best = {start: 0}
    parent: dict[Stacks, tuple[Stacks, Move]] = {}
    tie = itertools.count()  # FIFO among equal (f, -g): deterministic and reproducible
    heap = [(weight * must_move(start, goal), 0, next(tie), start)]
    expanded = 0
    while heap:
        _, neg_g, _, node = heapq.heappop(heap)
        g = -neg_g
        if g > best[node]:
            continue
        if is_solved(node, goal):
            moves = []
            while node in parent:
                node, mv = parent[node]
                moves.append(mv)
            return moves[::-1]
        expanded += 1
        if expanded > budget:
            raise PlanBudgetExceeded(f"A* gave up after {budget} expansions")
        for mv in legal_moves(node, max_height):
            nxt = apply_move(node, mv)
            if g + 1 < best.get(nxt, 1 << 30):
                best[nxt] = g + 1
                parent[nxt] = (node, mv)
                heapq.heappush(heap,
                               (g + 1 + weight * must_move(nxt, goal), -(g + 1), next(tie), nxt))
    raise PlanBudgetExceeded("the goal is unreachable from this configuration")
