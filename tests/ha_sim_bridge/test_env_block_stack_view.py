"""block-stack's side view as its docstring states it: an orthographic camera along +y, z up, a
grey wall."""
from functools import partial

import numpy as np

from ha_sim_bridge.envs.block_stack import BlockStackEnv

ENV = partial(BlockStackEnv, num_objects=5, image_size=96)


def test_each_cube_appears_where_the_orthographic_side_view_puts_it(env):
    obs, info = env.reset(seed=0, options={"start": [[0, 1, 2], [], [3], [4]],
                                           "goal": [[0, 1], [2], [3], [4]]})
    seg, size = info["segmentation"], env.image_size
    w = env.columns * env.cell / 2 + 0.01  # the view's half-width (x and z), centred on the stacks
    zc = env.max_height * env.cell / 2
    for i in range(5):
        x, _, z = info["positions"][i]
        rows, cols = np.nonzero(seg == i)
        # most of the 8 cm front face is visible
        assert len(rows) > 0.5 * (0.08 / (2 * w) * size) ** 2, i
        # image row 0 is the top
        col, row = (x + w) / (2 * w) * size, (zc + w - z) / (2 * w) * size
        assert (abs(cols.mean() + 0.5 - col) < 1.5
                and abs(rows.mean() + 0.5 - row) < 1.5), (i, cols.mean(), rows.mean())
    # lit from the camera's side: a front face keeps most of its colour (about 0.9; lit from
    # behind, 0.6)
    img = obs["image"].astype(np.float64)
    for i in range(5):
        rgb = img[seg == i].mean(axis=0) / 255
        assert rgb.sum() > 0.8 * info["colors"][i].sum(), i
    # the wall behind: the top corners, above every stack, are grey
    for corner in (img[2, 2], img[2, -3]):
        assert np.ptp(corner) < 10 and 30 < corner.mean() < 150, corner


def test_one_cube_is_the_smallest_world():
    e = BlockStackEnv(num_objects=1, image_size=32)
    try:
        _, info = e.reset(seed=0)
        assert info["num_constraints"] == 1 and info["min_steps"] == 1
        rows, _ = np.nonzero(info["segmentation"] == 0)
        assert len(rows) > 0
    finally:
        e.close()
