"""block-rearrange rules, seeding, check_env and bad actions."""
import warnings
from functools import partial

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ha_sim_bridge.envs import InvalidActionError, fractional_success, make_env

ENV = partial(make_env, "block-rearrange", num_objects=4)


def test_check_env_clean():
    e = make_env("block-rearrange", num_objects=5, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(e)
    e.close()


def test_same_seed_same_images(env):
    a, _ = env.reset(seed=7)
    other = make_env("block-rearrange", num_objects=4)
    b, _ = other.reset(seed=7)
    c, _ = other.reset(seed=8)
    other.close()
    assert np.array_equal(a["image"], b["image"]) and np.array_equal(a["goal"], b["goal"])
    assert not np.array_equal(a["image"], c["image"])


@pytest.mark.parametrize("n", [1, 4, 7, 8, 10, 15])
def test_initial_cells_distinct_and_off_goals(n):
    e = make_env("block-rearrange", num_objects=n)
    for seed in range(5):
        _, info = e.reset(seed=seed)
        start = {tuple(p) for p in np.round(info["positions"][:, :2], 3)}
        goal = {tuple(p) for p in np.round(info["goal_positions"][:, :2], 3)}
        assert len(start) == n and len(goal) == n
        if 2 * n <= 16:
            assert not start & goal
        else:
            assert not np.any(np.all(np.isclose(info["positions"], info["goal_positions"]),
                                     axis=1))
        assert info["num_satisfied"] == 0 and info["fractional_success"] == 0.0
    e.close()


@pytest.mark.parametrize("n", [0, 16, 17])
def test_counts_without_a_buildable_task_are_refused(n):
    with pytest.raises(ValueError,
                       match=rf"^num_objects: block-rearrange holds 1\.\.15 objects, got {n}$"):
        make_env("block-rearrange", num_objects=n)


def test_oracle_solves_the_fullest_grid():
    """15 cubes leave one free cell, through which the oracle still solves every task."""
    e = make_env("block-rearrange", num_objects=15)
    for seed in range(3):
        _, info = e.reset(seed=seed)
        for _ in range(int(info["horizon"])):
            _, _, terminated, _, info = e.step(e.oracle_action())
            if terminated:
                break
        assert info["fractional_success"] == 1.0
    e.close()


def test_pick_threshold_nearest_cube_and_snapping(env):
    """Pick: the nearest cube, if within sqrt(2) cells (0.1414 m) of w; place: the nearest cell."""
    _, info = env.reset(seed=0)
    start = info["positions"].copy()
    # at seed 0 the cubes stand at (0.05, -0.15), (0.15, 0.05), (0.05, 0.15), (-0.05, -0.05)
    assert np.allclose(start[:, :2], [[0.05, -0.15], [0.15, 0.05], [0.05, 0.15], [-0.05, -0.05]])
    free = np.array([-0.15, -0.15, env.z])  # a free corner cell
    # (0.19, -0.19) is 0.1456 m from cube 0 and farther from the rest: nothing is picked
    _, _, _, _, info = env.step(env.make_action([0.19, -0.19, 0.04], free))
    assert info["action_status"] == "missed" and np.array_equal(info["positions"], start)
    # (0.09, 0.10) is within the threshold of cubes 1 (0.078 m) and 2 (0.064 m): the nearer, 2,
    # moves, and a place point off the cell centre snaps to it
    _, _, _, _, info = env.step(env.make_action([0.09, 0.10, 0.04], free + [0.03, -0.03, 0]))
    assert info["action_status"] == "moved"
    assert np.allclose(info["positions"][2], free)
    assert np.array_equal(np.delete(info["positions"], 2, axis=0), np.delete(start, 2, axis=0))
    # (0.18, -0.18) is 0.1334 m from cube 0: picked, although w is off the grid's square
    _, _, _, _, info = env.step(env.make_action([0.18, -0.18, 0.04], [0.15, -0.15, 0.04]))
    assert info["action_status"] == "moved"
    assert np.allclose(info["positions"][0], [0.15, -0.15, env.z])


def test_goal_threshold_is_the_goal_cell_not_the_pick_threshold(env):
    """A cube one cell (0.1 m) from its goal is within the pick threshold but not at its goal."""
    _, info = env.reset(seed=0)
    assert (env.goal_threshold == pytest.approx(0.05)
            and env.pick_threshold == pytest.approx(0.1 * np.sqrt(2)))
    goal0 = info["goal_positions"][0]
    assert np.allclose(goal0[:2], [-0.15, 0.15])  # cube 0 starts at (0.05, -0.15)
    _, _, _, _, info = env.step(env.make_action(info["positions"][0], [-0.15, 0.05, 0.04]))
    assert (info["action_status"] == "moved"
            and np.allclose(info["positions"][0][:2], [-0.15, 0.05]))
    assert not info["satisfied"][0] and info["fractional_success"] == 0.0
    _, _, _, _, info = env.step(env.make_action(info["positions"][0], goal0))
    assert info["action_status"] == "moved" and info["satisfied"][0]
    assert info["fractional_success"] == pytest.approx(0.25)


def test_occupied_target_is_a_noop(env):
    _, info = env.reset(seed=1)
    before = info["positions"].copy()
    _, _, _, _, info = env.step(env.make_action(before[0], before[1]))
    assert info["action_status"] == "occupied"
    assert np.array_equal(info["positions"], before)


def test_a_place_point_beyond_the_grid_snaps_to_the_nearest_cell(env):
    """The paper's rule: snap to the cell nearest w + dw from anywhere (no out-of-workspace
    no-op)."""
    _, info = env.reset(seed=2)
    start = info["positions"].copy()
    # at seed 2 the cubes stand at (-0.05, -0.15), (0.15, -0.15), (0.15, -0.05), (-0.05, -0.05)
    assert np.allclose(start[:, :2],
                       [[-0.05, -0.15], [0.15, -0.15], [0.15, -0.05], [-0.05, -0.05]])
    # cell centres are at +-0.05 and +-0.15 m: far beyond the +x+y corner the nearest is (0.15,
    # 0.15)
    _, _, _, _, info = env.step(env.make_action(start[0], [0.9, 0.7, 0.04]))
    assert info["action_status"] == "moved"
    assert np.allclose(info["positions"][0], [0.15, 0.15, env.z])
    assert np.array_equal(info["positions"][1:], start[1:])
    # just past the -x edge (the grid's half-width is 0.2 m) lands on the x = -0.15 column
    _, _, _, _, info = env.step(env.make_action(info["positions"][0], [-0.23, 0.04, 0.04]))
    assert info["action_status"] == "moved"
    assert np.allclose(info["positions"][0], [-0.15, 0.05, env.z])
    # beyond the -y edge, under cube 1's column: that cell is taken, so nothing moves
    _, _, _, _, info = env.step(env.make_action(info["positions"][0], [0.16, -0.6, 0.04]))
    assert info["action_status"] == "occupied"
    assert np.allclose(info["positions"][0], [-0.15, 0.05, env.z])


def test_invalid_actions_are_refused(env):
    obs, info = env.reset(seed=2)
    before = info["positions"].copy()
    for bad in ([np.nan] * 6, [0.0] * 5, [np.inf, 0, 0, 0, 0, 0], "abc",
                [1e300, 0, 0, 1e300, 0, 0]):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # refused before any arithmetic can overflow
            with pytest.raises(InvalidActionError):
                env.step(bad)
    _, _, _, _, info = env.step(env.make_action(before[0], before[0]))
    assert info["action_status"] == "unchanged"
    assert np.array_equal(info["positions"], before) and info["steps"] == 1


def test_fractional_success_metric():
    assert fractional_success(0, 2, 4) == 0.5
    assert fractional_success(1, 4, 4) == 1.0
    assert fractional_success(2, 1, 4) == -0.5  # undoing a satisfied constraint counts against
    assert fractional_success(3, 3, 3) == 1.0  # nothing to do


def test_oracle_solves_and_episode_ends(env):
    _, info = env.reset(seed=3)
    for _ in range(info["horizon"]):
        _, reward, term, trunc, info = env.step(env.oracle_action())
        if term:
            break
    assert term and info["fractional_success"] == 1.0 and info["is_success"]


def test_horizon_truncates(env):
    _, info = env.reset(seed=4)
    assert info["horizon"] == 2 * info["min_steps"] == 8
    for i in range(info["horizon"]):
        _, _, term, trunc, info = env.step([0, 0, 0, 0, 0, 0])
    assert trunc and not term


def test_partial_goal_image_shows_only_constrained():
    e = make_env("block-rearrange", num_objects=6, setting="partial")
    _, info = e.reset(seed=5)
    shown = set(np.unique(info["goal_segmentation"])) - {-1}
    assert shown == set(np.flatnonzero(info["constrained"]).tolist())
    assert 1 <= info["num_constraints"] < 6
    e.close()
