"""A constraint holds at exactly goal_threshold from its goal (inclusive), not a hair beyond."""
from __future__ import annotations

import numpy as np

from ha_sim_bridge.envs import make_env


def test_satisfied_is_inclusive_at_the_goal_threshold():
    env = make_env("block-rearrange", num_objects=2)
    try:
        env.reset(seed=0)
        t = env.task
        t.goal_positions[:] = env.cells[[0, 15]]
        t.positions[:] = t.goal_positions
        c, d = float(t.goal_positions[0, 0]), env.goal_threshold
        x = c + d
        for _ in range(64):  # the float whose distance from c is exactly the threshold
            if x - c == d:
                break
            x = np.nextafter(x, -np.inf) if x - c > d else np.nextafter(x, np.inf)
        assert x - c == d
        t.positions[0, 0] = x
        assert env.satisfied().tolist() == [True, True]
        t.positions[0, 0] = np.nextafter(x, np.inf)
        assert env.satisfied().tolist() == [False, True]
    finally:
        env.close()
