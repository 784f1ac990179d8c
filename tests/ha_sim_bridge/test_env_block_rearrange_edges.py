"""block-rearrange at its edges: defaults, the workspace box, the inclusive pick threshold, a
2-cycle of goals, min_steps and rewards in the partial setting, and the action dtype."""
from __future__ import annotations

from functools import partial

import numpy as np

from ha_sim_bridge.envs.block_rearrange import BlockRearrangeEnv

ENV = partial(BlockRearrangeEnv, num_objects=2)
ENV_RESET_SEED = 0


def test_defaults_and_the_workspace_box():
    e = BlockRearrangeEnv()
    try:
        assert (e.num_objects, e.setting, e.image_size, e.horizon_factor,
                e.render_mode) == (4, "complete", 64,
                                 2.0, None)
        # the 4 x 4 grid of 0.1 m cells
        np.testing.assert_allclose(e.workspace_low, [-0.2, -0.2, 0.0])
        np.testing.assert_allclose(e.workspace_high, [0.2, 0.2, 0.08])  # up to a cube's top
        e.reset(seed=0)
        assert e.render() is None
    finally:
        e.close()
    drawn = BlockRearrangeEnv(render_mode="rgb_array")
    try:
        obs, _ = drawn.reset(seed=0)
        np.testing.assert_array_equal(drawn.render(),
                                      obs["image"] if isinstance(obs, dict) else obs)
    finally:
        drawn.close()


def _exactly_at(c: float, d: float) -> float:
    """A float x with x - c == d exactly in float64 (searched by ulps), or None."""
    x = c + d
    for _ in range(64):
        if x - c == d:
            return x
        x = np.nextafter(x, -np.inf) if x - c > d else np.nextafter(x, np.inf)
    return None


def test_the_pick_threshold_is_inclusive(env):
    """Cube 0 in one corner, cube 1 in the opposite one: a point exactly pick_threshold from cube
    0 (to the last bit) picks it, one a nanometre further picks nothing."""
    env.task.positions[:] = env.cells[[0, 15]]
    c = env.task.positions[0].astype(np.float64)
    thr = env.pick_threshold
    for axis in (0, 1):
        x = _exactly_at(float(c[axis]), thr)
        if x is not None:
            break
    assert x is not None, "no float lies exactly pick_threshold from the cube"
    point = c.copy()
    point[axis] = x
    assert np.linalg.norm(c[:2] - point[:2]) == thr
    assert env.object_at(point) == 0
    point[axis] += 1e-9
    assert env.object_at(point) == -1


def test_a_two_cycle_moves_the_first_goals_blocker_to_the_first_free_cell(env):
    """Cube 0's goal is cube 1's cell and cube 1's goal cube 0's: the oracle moves cube 1 (the
    blocker of the first unsatisfied goal) to the lowest-numbered free cell."""
    a, b = 5, 10
    env._cell_of = np.array([a, b])
    env._goal_cell = np.array([b, a])
    t = env.task
    t.positions[:] = env.cells[[a, b]]
    t.goal_positions[:] = env.cells[[b, a]]
    action = env.oracle_action().astype(np.float64)
    np.testing.assert_allclose(action[:3], env.cells[b], atol=1e-6)
    np.testing.assert_allclose(action[:3] + action[3:], env.cells[0], atol=1e-6)  # cell 0 is free


def test_partial_setting_min_steps_and_rewards_count_only_constraints():
    e = BlockRearrangeEnv(num_objects=2, setting="partial")
    try:
        for seed in range(6):
            _, info = e.reset(seed=seed)
            constrained = np.asarray(info["constrained"])
            assert constrained.sum() == 1  # with two cubes the partial subset is one cube
            at_goal = np.linalg.norm(info["positions"][:, :2] - info["goal_positions"][:, :2],
                                     axis=1) < 1e-6
            assert info["min_steps"] == int((constrained & ~at_goal).sum()) == 1
            rewards, term = [], False
            while not term:
                _, r, term, trunc, info = e.step(e.oracle_action())
                rewards.append(r)
                assert not trunc
            # the one constraint is worth the whole reward
            assert rewards[-1] == 1.0 and sum(rewards) == 1.0
    finally:
        e.close()


def test_actions_are_float32(env):
    a = env.make_action(np.array([0.05, 0.05, 0.04]), np.array([-0.15, 0.05, 0.04]))
    assert a.dtype == np.float32
    np.testing.assert_allclose(a, [0.05, 0.05, 0.04, -0.2, 0.0, 0.0], atol=1e-7)
