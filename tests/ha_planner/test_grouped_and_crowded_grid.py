"""Per-cluster quantiles (Alg. 1's tolerances), and block-rearrange's oracle on crowded grids (N >
8)."""
import numpy as np
import pytest

from ha_planner.grouped import group_mean, group_quantile
from ha_sim_bridge.envs import make_env


def test_group_quantile_is_the_nearest_rank_rounded_up_within_each_label():
    labels = np.array([0, 3, 0, 1, 0, 1])
    values = np.array([3.0, 5.0, 1.0, 20.0, 2.0, 10.0])
    # label 0: [1, 2, 3]; label 1: [10, 20]; label 2: none; label 3: [5]
    assert group_quantile(labels, values, 4, 0.5).tolist() == [2.0, 20.0, 0.0, 5.0]
    assert group_quantile(labels, values, 4, 0.0).tolist() == [1.0, 10.0, 0.0, 5.0]
    assert group_quantile(labels, values, 4, 1.0).tolist() == [3.0, 20.0, 0.0, 5.0]
    assert group_quantile(labels, values, 5, 0.9).tolist() == [3.0, 20.0, 0.0, 5.0, 0.0]
    assert group_quantile(np.zeros(0, np.int64), np.zeros(0), 2, 0.5).tolist() == [0.0, 0.0]


def test_group_mean_sums_rows_and_counts_per_label():
    sums, counts = group_mean(np.array([1, 0, 1]), np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]),
                              3)
    assert sums.tolist() == [[3.0, 4.0], [6.0, 8.0], [0.0, 0.0]] and counts.tolist() == [1, 2, 0]


def _check_blocker_goes_where_no_goal_needs_it(env, info, action):
    """A cube moved anywhere but its own goal goes to a free cell no unsatisfied goal needs, if one
    exists."""
    cells = env.cells[:, :2]
    at = [int(np.argmin(np.linalg.norm(cells - p[:2], axis=1))) for p in info["positions"]]
    goal = [int(np.argmin(np.linalg.norm(cells - p[:2], axis=1))) for p in info["goal_positions"]]
    i = int(np.argmin(np.linalg.norm(info["positions"][:, :2] - action[:2], axis=1)))
    dest = int(np.argmin(np.linalg.norm(cells - (action[:2] + action[3:5]), axis=1)))
    if dest == goal[i]:
        return
    needed = {goal[k] for k in range(len(at))
              if info["constrained"][k] and not info["satisfied"][k]}
    free = set(range(len(cells))) - set(at)
    assert dest in free and (dest not in needed
                             or free <= needed), (i, dest, sorted(needed), sorted(free))


@pytest.mark.parametrize("n", [9, 12, 15])
def test_the_oracle_clears_blockers_and_solves_crowded_grids_within_the_horizon(n):
    env = make_env("block-rearrange", num_objects=n)
    try:
        for seed in range(20):  # about one step in 30 moves a blocker
            _, info = env.reset(seed=seed)
            for _ in range(info["horizon"]):
                a = env.oracle_action()
                _check_blocker_goes_where_no_goal_needs_it(env, info, a)
                _, _, term, trunc, info = env.step(a)
                assert info["action_status"] == "moved", (n, seed, info["steps"])
                if term:
                    break
            assert term and info["fractional_success"] == 1.0, (n, seed)
            # solved: the oracle's action changes nothing
            _, _, _, _, info = env.step(env.oracle_action())
            assert info["action_status"] == "unchanged"
    finally:
        env.close()
