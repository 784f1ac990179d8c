"""block-rearrange rules, seeding, check_env and bad actions."""
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ha_sim_bridge.envs import InvalidActionError, fractional_success, make_env


@pytest.fixture
def env():
    e = make_env("block-rearrange", num_objects=4)
    yield e
    e.close()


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
            assert not np.any(np.all(np.isclose(info["positions"], info["goal_positions"]), axis=1))
        assert info["num_satisfied"] == 0 and info["fractional_success"] == 0.0
    e.close()


@pytest.mark.parametrize("n", [0, 16, 17])
def test_counts_without_a_buildable_task_are_refused(n):
    with pytest.raises(ValueError, match=r"1\.\.15 cubes"):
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


def test_pick_threshold_and_snapping(env):
    _, info = env.reset(seed=0)
    p0 = info["positions"][0].astype(np.float64)
    free = [c for c in env.cells if not np.any(np.all(np.isclose(info["positions"], c), axis=1))][0]
    # just outside the threshold: nothing is picked
    far = p0 + np.array([0.051, 0.0, 0.0])
    _, _, _, _, info = env.step(env.make_action(far, free + [0.03, -0.03, 0]))
    assert info["action_status"] == "missed"
    # inside the threshold, the place point snaps to the nearest cell centre
    _, _, _, _, info = env.step(env.make_action(p0 + [0.04, 0, 0], free + [0.03, -0.03, 0]))
    assert info["action_status"] == "moved"
    assert np.allclose(info["positions"][0], free)


def test_occupied_target_is_a_noop(env):
    _, info = env.reset(seed=1)
    before = info["positions"].copy()
    _, _, _, _, info = env.step(env.make_action(before[0], before[1]))
    assert info["action_status"] == "occupied"
    assert np.array_equal(info["positions"], before)


def test_out_of_workspace_and_nan(env):
    obs, info = env.reset(seed=2)
    before = info["positions"].copy()
    _, _, _, _, info = env.step(env.make_action(before[0], [0.35, 0.0, 0.04]))
    assert info["action_status"] == "out_of_workspace"
    for bad in ([np.nan] * 6, [0.0] * 5, [np.inf, 0, 0, 0, 0, 0], "abc", [1e300, 0, 0, 1e300, 0, 0]):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # refused before any arithmetic can overflow
            with pytest.raises(InvalidActionError):
                env.step(bad)
    _, _, _, _, info = env.step(env.make_action(before[0], before[0]))
    assert info["action_status"] == "unchanged"
    assert np.array_equal(info["positions"], before) and info["steps"] == 2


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


def test_random_move_action_always_moves(env):
    env.reset(seed=6)
    for _ in range(20):
        _, _, _, _, info = env.step(env.random_move_action())
        assert info["action_status"] == "moved"
