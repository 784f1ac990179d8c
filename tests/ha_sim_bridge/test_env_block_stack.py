"""block-stack (paper App. D): rules, tasks, oracle and Gymnasium contract (its A* planner:
test_stack_search.py)."""
from __future__ import annotations

import warnings
from functools import partial

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ha_sim_bridge.envs import InvalidActionError, make_env
from ha_sim_bridge.envs import stack_world as sw
from ha_sim_bridge.envs.block_stack import BlockStackEnv

# 4 objects: 0 under 1 in column 0, 2 under 3 in column 1
START = [[0, 1], [2, 3], [], []]
GOAL = [[0], [2], [1], [3]]


ENV = partial(BlockStackEnv, num_objects=4, image_size=32)


def _hand_made(env, start=START, goal=GOAL, **extra):
    return env.reset(seed=0, options={"start": start, "goal": goal, **extra})


def _act(env, pick, place):
    return env.step(env.make_action(pick, place))


def test_check_env_passes_with_warnings_as_errors():
    e = make_env("block-stack", num_objects=5)
    assert e.image_size == 96 and e.observation_space["image"].shape == (96, 96, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(e)
    e.close()


def test_same_seed_gives_identical_episodes():
    a, b = BlockStackEnv(num_objects=6, image_size=48), BlockStackEnv(num_objects=6, image_size=48)
    oa, ia = a.reset(seed=11)
    ob, ib = b.reset(seed=11)
    for _ in range(5):
        assert np.array_equal(oa["image"], ob["image"]) and np.array_equal(oa["goal"], ob["goal"])
        assert np.array_equal(ia["positions"], ib["positions"])
        act_a, act_b = a.random_move_action(), b.random_move_action()
        assert np.array_equal(act_a, act_b)
        oa, _, _, _, ia = a.step(act_a)
        ob, _, _, _, ib = b.step(act_b)
        assert ia["action_status"] == "moved"
    oc, _ = b.reset(seed=12)
    assert not np.array_equal(oc["goal"], a.reset(seed=11)[0]["goal"])


def test_layout_and_segmentation_match_the_side_view(env):
    _, info = _hand_made(env)
    assert np.allclose(info["positions"][:, 1], 0.0)
    assert info["heights"].tolist() == [0, 1, 0, 1]
    assert np.allclose(info["positions"][[0, 1], 2], [0.04, 0.14])
    seg, s = info["segmentation"], env.image_size
    half = env.columns * env.cell / 2 + 0.01
    for i, (x, _, z) in enumerate(info["positions"]):
        rows, cols = np.nonzero(seg == i)
        assert rows.size > 0
        # x to the right, z up, centred on (0, 0.2)
        assert abs((cols.mean() + 0.5) / s * 2 * half - half - x) < 0.02
        assert abs(0.2 + half - (rows.mean() + 0.5) / s * 2 * half - z) < 0.02


def test_only_the_top_block_can_be_picked(env):
    _hand_made(env)
    p = env.task.positions.copy()
    _, _, _, _, info = _act(env, p[0], env.cell_centre(3, 0))  # 0 lies under 1
    assert (info["action_status"] == "missed"
            and np.array_equal(info["positions"], p.astype(np.float32)))
    # inside the threshold
    _, _, _, _, info = _act(env, p[1] + [0.03, 0.0, -0.03], env.cell_centre(3, 0))
    assert (info["action_status"] == "moved"
            and info["positions"][1].tolist() == pytest.approx([0.15, 0, 0.04]))
    _, _, _, _, info = _act(env, [0.05, 0.0, 0.04], env.cell_centre(3, 1))  # empty column
    assert info["action_status"] == "missed" and info["steps"] == 3


def test_a_block_placed_in_midair_falls_onto_the_stack(env):
    _hand_made(env)
    _, _, _, _, info = _act(env, env.task.positions[3], env.cell_centre(2, 3))
    assert info["action_status"] == "moved"
    assert (info["heights"][3] == 0
            and info["positions"][3].tolist() == pytest.approx([0.05, 0, 0.04]))
    _, _, _, _, info = _act(env, env.task.positions[1], [0.06, 0.03, 0.39])  # y is ignored
    assert info["action_status"] == "moved" and info["heights"][1] == 1
    assert info["positions"][1].tolist() == pytest.approx([0.05, 0, 0.14])


def test_occupied_full_column_and_own_column(env):
    _hand_made(env, start=[[0, 1, 2], [3], [], []], goal=[[0, 1], [3], [2], []])
    p = env.task.positions.copy()
    _, _, _, _, info = _act(env, p[2], env.cell_centre(1, 0))  # level 0 of column 1 holds 3
    assert info["action_status"] == "occupied"
    _, _, _, _, info = _act(env, p[2], env.cell_centre(0, 3))  # its own column
    assert info["action_status"] == "unchanged"
    assert np.array_equal(info["positions"], p.astype(np.float32))
    e5 = BlockStackEnv(num_objects=5, image_size=16)
    e5.reset(seed=0,
             options={"start": [[0, 1, 2, 3], [4], [], []], "goal": [[0, 1, 2], [4], [3], []]})
    _, _, _, _, info = _act(e5, e5.task.positions[4], e5.cell_centre(0, 3))  # column 0 is full
    assert info["action_status"] == "occupied"
    e5.close()


def test_out_of_workspace_and_invalid_actions_change_nothing(env):
    obs, info0 = _hand_made(env)
    before = env.task.positions.copy()
    top = before[1]
    for place in ([0.25, 0, 0.04], [0.0, 0, 0.45], [-0.21, 0, 0.1], [0.1, 0, -0.02]):
        _, _, _, _, info = _act(env, top, place)
        assert info["action_status"] == "out_of_workspace"
    assert info["steps"] == 4 and np.array_equal(info["positions"], info0["positions"])
    for bad in ([np.nan, 0, 0, 0, 0, 0], [0, 0, 0, 0, np.inf, 0], [0.0] * 5):
        with pytest.raises(InvalidActionError):
            env.step(np.array(bad, dtype=np.float32))
    assert env._steps == 4 and np.array_equal(env.task.positions, before)
    assert np.array_equal(env._image, obs["image"])


def test_fractional_success_on_a_hand_made_task(env):
    _, info = _hand_made(env)
    assert info["satisfied"].tolist() == [True, False, True, False] and info["min_steps"] == 2
    assert info["fractional_success"] == 0.0 and info["horizon"] == 4
    _, r, term, _, info = _act(env, env.task.positions[1], env.cell_centre(2, 0))
    assert (r, term, info["fractional_success"]) == (0.25, False, 0.5)
    # breaks 0's constraint
    _, r, term, _, info = _act(env, env.task.positions[0], env.cell_centre(1, 2))
    assert info["heights"][0] == 2 and r == -0.25 and info["fractional_success"] == 0.0
    _, _, term, trunc, info = _act(env, env.task.positions[0], env.cell_centre(0, 0))
    # falls to level 0
    _, _, term, trunc, info = _act(env, env.task.positions[3], [0.15, 0.0, 0.3])
    assert term and not trunc and info["fractional_success"] == 1.0 and info["is_success"]


def test_bad_reset_options_raise(env):
    with pytest.raises(ValueError,
                       match=r"^'start' must hold each object 0\.\.3 exactly once, got "):
        _hand_made(env, start=[[0, 1], [2], [], []])
    with pytest.raises(ValueError, match="^'start' must be 4 columns of at most 4 objects$"):
        _hand_made(env, start=[[0, 1, 2, 3, 0], [], [], []])
    with pytest.raises(ValueError, match="^'goal' must be 4 columns of at most 4 objects$"):
        _hand_made(env, goal=[[0], [1], [2], [3], []])  # five columns, none too tall
    with pytest.raises(ValueError,
                       match="^reset options need both 'start' and 'goal', 'goal' is missing$"):
        env.reset(seed=0, options={"start": START})
    with pytest.raises(ValueError, match=r"^'constrained' must have shape \(4,\), got \(2,\)$"):
        _hand_made(env, constrained=[True, False])
    _, info = _hand_made(env, constrained=[1, 0, 1, 0])  # any truthy values: a bool mask
    assert (info["constrained"].dtype == bool
            and info["constrained"].tolist() == [True, False, True, False])
    with pytest.raises(ValueError,
                       match=r"^num_objects: block-stack holds 1\.\.15 objects, got 16$"):
        BlockStackEnv(num_objects=16)
    with pytest.raises(ValueError,
                       match=r"^num_objects: block-stack holds 1\.\.15 objects, got 0$"):
        BlockStackEnv(num_objects=0)
    with pytest.raises(ValueError, match="^goal_moves must be >= 1, got 0$"):
        BlockStackEnv(num_objects=3, goal_moves=0)
    # goals one move from the start
    one = BlockStackEnv(num_objects=3, goal_moves=1, image_size=32)
    try:
        assert one.goal_moves == 1
        for seed in range(5):
            _, info = one.reset(seed=seed)
            # one cube moved, two in place
            assert info["min_steps"] == 1 and info["num_satisfied"] == 2
    finally:
        one.close()


@pytest.mark.parametrize("setting", ["complete", "partial"])
def test_drawn_goals_are_reachable_and_some_hold_at_reset(setting):
    e = BlockStackEnv(num_objects=6, setting=setting, image_size=16)
    pre_satisfied = 0
    for seed in range(30):
        _, info = e.reset(seed=seed)
        assert info["num_satisfied"] < info["num_constraints"]
        assert 1 <= info["min_steps"] <= e.goal_moves
        assert info["min_steps"] >= sw.must_move(e._stacks, e._goal_spec)
        pre_satisfied += info["num_satisfied"] > 0
        goal = e._goal_stacks
        assert all(len(c) <= e.max_height
                   for c in goal) and sorted(sum(map(list, goal), [])) == list(range(6))
        visible = set(np.unique(info["goal_segmentation"]).tolist()) - {-1}
        assert visible == set(np.flatnonzero(info["constrained"]).tolist())
    assert pre_satisfied > 0
    e.close()


@pytest.mark.parametrize("setting", ["complete", "partial"])
def test_oracle_solves_five_object_tasks_in_min_steps(setting):
    e = BlockStackEnv(num_objects=5, setting=setting, image_size=16)
    for seed in range(10):
        _, info = e.reset(seed=seed)
        for _ in range(info["min_steps"]):
            _, _, term, _, info = e.step(e.oracle_action())
        assert term and info["fractional_success"] == 1.0
        assert info["steps"] == info["min_steps"] <= info["horizon"] / 2
        assert e.step(e.oracle_action())[4]["action_status"] == "unchanged"
    e.close()


def test_oracle_replans_after_random_detours():
    e = BlockStackEnv(num_objects=7, image_size=16, horizon_factor=10.0)
    for seed in range(5):
        e.reset(seed=seed)
        for _ in range(4):
            e.step(e.random_move_action())
        done = False
        while not done:
            _, _, term, trunc, info = e.step(e.oracle_action())
            assert info["action_status"] == "moved" or term
            done = term or trunc
        assert term
    e.close()


@pytest.mark.parametrize("n", [10, 15])
def test_many_objects_work(n):
    e = make_env("block-stack", num_objects=n, image_size=40)
    obs, info = e.reset(seed=3)
    assert obs["image"].shape == (40, 40, 3) and info["positions"].shape == (n, 3)
    assert len(set(map(tuple, np.round(info["positions"], 3)))) == n  # distinct cells
    for _ in range(3):
        assert e.step(e.random_move_action())[4]["action_status"] == "moved"
    _, info = e.reset(seed=4)
    for _ in range(info["min_steps"]):
        _, _, term, _, info = e.step(e.oracle_action())
    assert term
    e.close()


def test_newly_satisfied_counts_only_constraints_unsatisfied_at_reset(env):
    """Fractional success drops when a constraint that held at reset breaks; newly_satisfied does
    not."""
    _, info = _hand_made(env)  # cubes 0 and 2 are at their goals at reset, 1 and 3 are not
    assert info["fractional_success"] == 0.0 and info["newly_satisfied"] == 0.0
    c = env.cell_centre
    # 1 onto its goal column: one of the two unsatisfied now holds
    steps = [((0, 1), (2, 0), 0.5, 0.5),
             # 0 leaves its goal: back to no net change, 1 still counts
             ((0, 0), (3, 0), 0.0, 0.5),
             ((1, 1), (0, 0), 0.0, 0.5),  # 3 to column 0 (not its goal)
             # 2 leaves its goal too: below zero; newly_satisfied stays
             ((1, 0), (2, 1), -0.5, 0.5)]
    for (pick, place, fs, newly) in steps:
        _, _, _, _, info = _act(env, c(*pick), c(*place))
        assert info["action_status"] == "moved"
        assert (info["fractional_success"] == pytest.approx(fs)
                and info["newly_satisfied"] == pytest.approx(newly))


def test_over_budget_search_falls_back_to_a_weighted_plan_that_the_oracle_follows(env):
    env.plan_budget = 1  # A* gives up at once: the weighted search (10 x the budget) plans instead
    with pytest.raises(sw.PlanBudgetExceeded):
        sw.plan(sw.random_stacks(4, 4, 4, np.random.default_rng(0)), sw.StackGoal.from_stacks(
            tuple(tuple(c) for c in GOAL), np.ones(4, bool)), env.max_height, env.plan_budget)
    _, info = _hand_made(env)
    # 1 onto column 2 and 3 onto column 3: the weighted plan is shortest here
    assert info["min_steps"] == 2
    for _ in range(info["min_steps"]):
        _, _, term, _, info = env.step(env.oracle_action())
        assert info["action_status"] == "moved"
    assert term and info["is_success"]


def test_colours_goal_only_options_and_the_workspace_edges(env):
    for seed in range(3):
        _, info = env.reset(seed=seed)
        c = info["colors"]
        # uniform in RGB [0, 1]
        assert c.shape == (4, 3) and c.min() >= 0.0 and c.max() <= 1.0 and c.std() > 0.1
    with pytest.raises(ValueError,
                       match="^reset options need both 'start' and 'goal', 'start' is missing$"):
        env.reset(seed=0, options={"goal": GOAL})
    _hand_made(env)
    assert env.object_at(np.array([0.0, 0.0, 0.35])) == -1  # nothing there
    # a place point on the workspace's edge is inside: x = 0.2 is column 3, z = 0 the table
    _, _, _, _, info = _act(env, env.cell_centre(0, 1), [0.2, 0.0, 0.0])
    assert info["action_status"] == "moved" and info["heights"][1] == 0
    assert env.task.positions[1][0] == pytest.approx(0.15)
    # x = -0.2, z = 0.4: column 0
    _, _, _, _, info = _act(env, env.cell_centre(1, 1), [-0.2, 0.0, 0.4])
    assert info["action_status"] == "moved" and info["heights"][3] == 1  # falls onto cube 0
    for off in ([0.2 + 1e-5, 0.0, 0.1], [0.0, 0.0, -1e-5], [-0.2 - 1e-5, 0.0, 0.1],
                [0.0, 0.0, 0.4 + 1e-5]):
        _, _, _, _, info = _act(env, env.cell_centre(0, 1), off)
        assert info["action_status"] == "out_of_workspace", off


def test_stack_goal_levels_keep_supports_as_any_and_nothing_above_the_top_constraint():
    cons = np.array([False, True, False, False, True])
    goal = sw.StackGoal.from_stacks(((0, 1, 2), (3,), (4,), ()), cons)
    # column 0: 1 is constrained on top of an unconstrained support 0; 2 above it is not required
    assert goal.levels == ((sw.ANY, 1), (), (4,), ())
    full = sw.StackGoal.from_stacks(((0, 1, 2), (3,), (4,), ()), np.ones(5, bool))
    assert full.levels == ((0, 1, 2), (3,), (4,), ())


def test_random_stacks_fill_every_place_and_a_full_world_has_no_move():
    rng = np.random.default_rng(0)
    stacks = sw.random_stacks(16, 4, 4, rng)  # exactly full
    assert sorted(o for c in stacks
                  for o in c) == list(range(16)) and all(len(c) == 4 for c in stacks)
    with pytest.raises(ValueError, match="^no legal move: every column is full$"):
        sw.random_move(stacks, 4, rng)
    with pytest.raises(ValueError, match="^17 objects do not fit in 4 columns of height 4$"):
        sw.random_stacks(17, 4, 4, rng)


def test_render_returns_the_current_image_once_reset():
    e = BlockStackEnv(num_objects=3, image_size=32, render_mode="rgb_array")
    try:
        assert e.render() is None  # no task yet
        obs, _ = e.reset(seed=0)
        frame = e.render()
        assert np.array_equal(frame, obs["image"]) and frame is not e.render()  # a copy each time
    finally:
        e.close()
    plain = BlockStackEnv(num_objects=3, image_size=32)
    try:
        plain.reset(seed=0)
        assert plain.render() is None  # no render mode
    finally:
        plain.close()
