"""block-stack's A* (stack_world.plan): its budget counts expansions, its plans are shortest on
larger tasks than the env tests use, and must_move counts every object that has to move (by
hand)."""
import numpy as np
import pytest
from test_env_block_stack import _bfs_length

from ha_sim_bridge.envs import stack_world as sw


def test_the_budget_counts_expansions_of_unsolved_configurations():
    start = ((0, 1), (), (), ())
    goal = sw.StackGoal.from_stacks(((0,), (1,), (), ()), np.ones(2, bool))  # one move away
    assert sw.plan(start, goal, 4, budget=1) == [(0, 1)]  # one expansion (the start) is enough
    with pytest.raises(sw.PlanBudgetExceeded, match="^A\\* gave up after 0 expansions$"):
        sw.plan(start, goal, 4, budget=0)
    # already solved: nothing to expand
    assert sw.plan(((0,), (1,), (), ()), goal, 4, budget=0) == []


def test_plans_are_shortest_on_six_and_seven_object_tasks():
    rng = np.random.default_rng(7)
    for _ in range(12):
        n = int(rng.integers(6, 8))
        start = sw.random_stacks(n, 4, 4, rng)
        goal = start
        for _ in range(n):
            goal = sw.apply_move(goal, sw.random_move(goal, 4, rng))
        spec = sw.StackGoal.from_stacks(goal, rng.random(n) < 0.7)
        moves = sw.plan(start, spec, 4)
        node = start
        for mv in moves:
            node = sw.apply_move(node, mv)
        assert sw.is_solved(node, spec) and len(moves) == _bfs_length(start, spec, 4)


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
        start = sw.random_stacks(n, 4, 4, rng)
        goal = start
        for _ in range(2 * n):
            goal = sw.apply_move(goal, sw.random_move(goal, 4, rng))
        spec = sw.StackGoal.from_stacks(goal, np.ones(n, bool))
        moves = sw.plan(start, spec, 4, budget=200_000, weight=2.0)
        node = start
        for mv in moves:
            assert mv in set(sw.legal_moves(node, 4))
            node = sw.apply_move(node, mv)
        assert sw.is_solved(node,
                            spec) and len(moves) >= len(sw.plan(start, spec, 4, budget=200_000))
