"""block-stack's A* (stack_world.plan): its budget counts expansions, its plans are shortest on
larger tasks than the env tests use, and must_move counts every object that has to move (by
hand)."""
from collections import deque

import numpy as np
import pytest

from ha_sim_bridge.envs import stack_world as sw


def _bfs_length(start: sw.Stacks, goal: sw.StackGoal, max_height: int) -> int:
    seen, frontier = {start}, deque([(start, 0)])
    while frontier:
        node, g = frontier.popleft()
        if sw.is_solved(node, goal):
            return g
        for mv in sw.legal_moves(node, max_height):
            nxt = sw.apply_move(node, mv)
            if nxt not in seen:
                seen.add(nxt)
                frontier.append((nxt, g + 1))
    raise AssertionError("unreachable")


def _scrambled(rng: np.random.Generator, n: int, moves: int) -> tuple[sw.Stacks, sw.Stacks]:
    """A random start of n objects in 4 columns of 4 and the stacks ``moves`` random moves away."""
    start = sw.random_stacks(n, 4, 4, rng)
    goal = start
    for _ in range(moves):
        goal = sw.apply_move(goal, sw.random_move(goal, 4, rng))
    return start, goal


def _played(start: sw.Stacks, moves: list) -> sw.Stacks:
    """The stacks after ``moves``, each checked legal on the way."""
    node = start
    for mv in moves:
        assert mv in set(sw.legal_moves(node, 4))
        node = sw.apply_move(node, mv)
    return node


@pytest.mark.parametrize("seed, sizes, scramble, share", [
    (0, (2, 6), 6, 0.6),  # small tasks, 6 random moves away
    (7, (6, 8), None, 0.7),  # six and seven objects, n moves away
])
def test_astar_plans_are_shortest(seed, sizes, scramble, share):
    rng = np.random.default_rng(seed)
    for _ in range(15):
        n = int(rng.integers(*sizes))
        start, goal = _scrambled(rng, n, scramble or n)
        spec = sw.StackGoal.from_stacks(goal, rng.random(n) < share)
        moves = sw.plan(start, spec, 4)
        assert sw.is_solved(_played(start, moves), spec)
        assert sw.must_move(start, spec) <= len(moves) == _bfs_length(start, spec, 4)


def test_astar_gives_up_past_its_budget():
    far = ((0, 1, 2, 3), (4, 5, 6, 7), (8, 9, 10, 11), (12,))
    goal = sw.StackGoal.from_stacks(((12, 11, 10, 9), (8, 7, 6, 5), (4, 3, 2, 1), (0,)),
                                    np.ones(13, bool))
    with pytest.raises(sw.PlanBudgetExceeded):
        sw.plan(far, goal, 4, budget=10)


def test_the_budget_counts_expansions_of_unsolved_configurations():
    start = ((0, 1), (), (), ())
    goal = sw.StackGoal.from_stacks(((0,), (1,), (), ()), np.ones(2, bool))  # one move away
    assert sw.plan(start, goal, 4, budget=1) == [(0, 1)]  # one expansion (the start) is enough
    with pytest.raises(sw.PlanBudgetExceeded, match="^A\\* gave up after 0 expansions$"):
        sw.plan(start, goal, 4, budget=0)
    # already solved: nothing to expand
    assert sw.plan(((0,), (1,), (), ()), goal, 4, budget=0) == []


def test_must_move_counts_each_object_that_has_to_move():
    cons = np.ones(5, bool)
    goal = sw.StackGoal.from_stacks(((0, 1), (2,), (3, 4), ()), cons)
    assert sw.must_move(((0, 1), (2,), (3, 4), ()), goal) == 0
    # column 0 holds 0 then 4 (4 is wrong there, 1 is missing): 4 must go; column 2 lacks 4: 3
    # stays
    assert sw.must_move(((0, 4), (2,), (3,), (1,)), goal) == 2  # 4 off column 0, 1 off column 3
    # column 1 is finished (2), but 3 and 4 sit on it: both must go; column 2 (empty) needs 3 and 4
    assert sw.must_move(((0, 1), (2, 3, 4), (), ()), goal) == 2
    # two columns each with a misplaced bottom: everything in them must move
    assert sw.must_move(((1, 0), (4, 3), (2,), ()), goal) == 5


def test_weighted_plans_are_valid_and_no_shorter_than_the_shortest():
    rng = np.random.default_rng(11)
    for _ in range(12):
        n = int(rng.integers(6, 9))
        start, goal = _scrambled(rng, n, 2 * n)
        spec = sw.StackGoal.from_stacks(goal, np.ones(n, bool))
        moves = sw.plan(start, spec, 4, budget=200_000, weight=2.0)
        assert sw.is_solved(_played(start, moves),
                            spec) and len(moves) >= len(sw.plan(start, spec, 4, budget=200_000))
