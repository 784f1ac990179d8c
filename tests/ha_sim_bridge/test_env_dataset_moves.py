"""The scripted moves the offline dataset is made of (block-stack): legal, jittered picks, exact
places."""
from functools import partial

import numpy as np
import pytest

from ha_sim_bridge.envs.block_stack import BlockStackEnv

ENV = partial(BlockStackEnv, num_objects=5, image_size=32)


def test_cell_centres(env):
    assert env.cell_centre(0, 0).tolist() == pytest.approx([-0.15, 0.0, 0.04])
    assert env.cell_centre(3, 2).tolist() == pytest.approx([0.15, 0.0, 0.24])


def test_random_moves_are_legal_jittered_on_both_sides_and_land_on_top(env):
    offsets = []
    for seed in range(4):
        env.reset(seed=seed)
        for _ in range(10):
            stacks = env._stacks
            a = env.random_move_action()
            pick, place = a[:3].astype(np.float64), (a[:3] + a[3:]).astype(np.float64)
            d = int(np.argmin(np.abs(env.column_x - pick[0])))
            top = stacks[d][-1]
            offsets.append(pick - env.task.positions[top])
            q = int(np.argmin(np.abs(env.column_x - place[0])))
            assert q != d and len(stacks[q]) < env.max_height
            # the top of column q
            assert np.allclose(place, env.cell_centre(q, len(stacks[q])), atol=1e-6)
            _, _, _, _, info = env.step(a)
            assert info["action_status"] == "moved" and env._stacks[q][-1] == top
    offsets = np.array(offsets)
    assert np.all(np.abs(offsets[:, [0, 2]])
                  <= 0.01 + 1e-6) and np.all(np.abs(offsets[:, 1]) < 1e-6)
    assert ((offsets[:, [0, 2]] > 0.002).any(axis=0).all()
            and (offsets[:, [0, 2]] < -0.002).any(axis=0).all())
