"""tabletop-rearrange on robogym's fixed grid, checked against the paper's fork (alyd/robogymi3):
cells and corners, goals off the initial cells, box footprints, the demonstration collector, and
the continuous variant left exactly as it was."""
from __future__ import annotations

import hashlib
import warnings
from functools import partial

import h5py
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ha_sim_bridge.dataset import DatasetError, episode_seed, generate
from ha_sim_bridge.envs import make_env
from ha_sim_bridge.envs.placement import PlacementError, grid_shape, place_in_grid

HALF = np.array([0.3, 0.4])  # the paper's 0.6 x 0.8 table
ENV = partial(make_env, "tabletop-rearrange", num_objects=4, mesh_set="shapes")
ENV_RESET_SEED = 0


def _cells(env, xy, box):
    """Each centre's (col, row), from robogym's corner rule: centre = low corner + half size."""
    _, _, cell = grid_shape(box, env.table_half)
    return (xy - box + env.table_half) / cell


def test_grid_routine_puts_hand_made_boxes_on_robogyms_cell_corners():
    box = np.array([[0.035, 0.02], [0.01, 0.06], [0.02, 0.03]])
    # place_objects_in_grid: columns = width // largest width, rows = height // largest height
    assert (int(0.6 // 0.07), int(0.8 // 0.12)) == (8, 6)
    cols, rows, cell = grid_shape(box, HALF)
    assert (cols, rows) == (8, 6)
    np.testing.assert_allclose(cell, [0.6 / 8, 0.8 / 6])  # cells stretched to fill the table
    for seed in range(20):
        centres, cells = place_in_grid(box, HALF, np.random.default_rng(seed))
        corner = centres - box  # each bounding box's low corner ...
        want = -HALF + np.stack([cells % cols, cells // cols], axis=1) * cell
        np.testing.assert_allclose(corner, want, atol=1e-12)  # ... is its cell's low corner
        assert len(set(cells.tolist())) == 3 and cells.max() < cols * rows
        assert np.all(centres + box <= HALF + 1e-12) and np.all(centres - box >= -HALF - 1e-12)


def test_the_grid_has_no_random_origin_and_no_jitter():
    box = np.full((4, 2), 0.045)  # 0.09 wide: 6 x 8 cells of 0.1 (0.6 // 0.1 is 5 in floats)
    seen = set()
    for seed in range(50):
        centres, _ = place_in_grid(box, HALF, np.random.default_rng(seed))
        seen |= {tuple(np.round(c, 9)) for c in centres}
    lattice = {(round(-0.3 + 0.1 * c + 0.045, 9), round(-0.4 + 0.1 * r + 0.045, 9))
               for c in range(6) for r in range(8)}
    assert seen <= lattice and len(seen) > 30  # 48 fixed places, most of them used


def test_a_grid_too_small_is_refused_and_taken_cells_are_skipped():
    box = np.full((3, 2), 0.15)  # 2 x 2 cells of 0.3 x 0.4
    with pytest.raises(PlacementError, match="free cells"):
        place_in_grid(box, HALF, np.random.default_rng(0), taken=np.array([0, 1]))
    _, cells = place_in_grid(box[:2], HALF, np.random.default_rng(0), taken=np.array([0, 3]))
    assert sorted(cells.tolist()) == [1, 2]


@pytest.mark.parametrize("n", [4, 7])
def test_goals_never_take_an_initial_cell_and_every_object_has_one(n):
    env = make_env("tabletop-rearrange", num_objects=n, mesh_set="shapes")
    try:
        for seed in range(15):
            _, info = env.reset(seed=seed)
            box = env._box
            start = _cells(env, info["positions"][:, :2], box)
            goal = _cells(env, info["goal_positions"][:, :2], box)
            np.testing.assert_allclose(start, np.round(start), atol=1e-5)  # float32 info
            np.testing.assert_allclose(goal, np.round(goal), atol=1e-5)
            cols = grid_shape(box, env.table_half)[0]
            s = {int(c + cols * r) for c, r in np.round(start)}
            g = {int(c + cols * r) for c, r in np.round(goal)}
            assert len(s) == len(g) == n and not s & g  # distinct cells, goals off initial ones
            assert info["constrained"].all() and env.task.min_steps == n  # the paper: all move
    finally:
        env.close()


def test_footprints_are_boxes_that_may_touch(env):
    t = env.task
    env._box = np.array([[0.05, 0.02], [0.05, 0.02], [0.02, 0.02], [0.02, 0.02]])
    env._fit = env.table_half - env._box
    t.positions[:, :2] = [[-0.2, 0.0], [0.2, 0.3], [0.2, -0.3], [-0.2, -0.3]]
    # object 1 beside object 0, boxes touching in x: circles of radius 0.05 would overlap
    assert not len(env.blockers(1, np.array([-0.1, 0.01])))
    assert env.blockers(1, np.array([-0.1 + 1e-4, 0.039])).tolist() == []
    assert env.blockers(1, np.array([-0.1 - 1e-4, 0.039])).tolist() == [0]
    assert env.blockers(1, np.array([-0.2, 0.0399])).tolist() == [0]  # overlap in y
    assert env.blockers(1, np.array([-0.2, 0.0401])).tolist() == []
    _, _, _, _, info = env.step(env.make_action(t.positions[1], [-0.1, 0.0, t.positions[1, 2]]))
    assert info["action_status"] == "moved"
    _, _, _, _, info = env.step(env.make_action(t.positions[2], [-0.19, 0.0, t.positions[2, 2]]))
    assert info["action_status"] == "occupied"


def test_an_edge_cell_place_is_on_the_table(env):
    """A box in an edge cell touches the table's edge; a float32 place rounds past it."""
    x = env._fit[0, 0]
    assert env.fits_table(0, np.array([x + 5e-7, 0.0]))
    assert not env.fits_table(0, np.array([x + 5e-6, 0.0]))
    cont = make_env("tabletop-rearrange-continuous", num_objects=4, mesh_set="shapes")
    try:
        cont.reset(seed=0)
        x = cont._fit[0, 0]
        assert cont.fits_table(0, np.array([x, 0.0]))
        assert not cont.fits_table(0, np.array([x + 5e-7, 0.0]))  # as before: to 1e-9
    finally:
        cont.close()


def test_the_grid_env_passes_check_env():
    e = make_env("tabletop-rearrange", num_objects=3, mesh_set="shapes")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            check_env(e, skip_render_check=True)
    finally:
        e.close()


def test_every_demonstration_transition_is_a_cell_to_cell_move(tmp_path):
    ds = generate("tabletop-rearrange", tmp_path / "d", episodes=6, num_objects=4,
                  shard_size=3, progress=False)
    assert ds.meta["collector"] == "demonstration"  # the env's default collector
    env = make_env("tabletop-rearrange", num_objects=4)
    try:
        for shard in sorted((tmp_path / "d").glob("shard-*.h5")):
            with h5py.File(shard) as f:
                actions, moved, pos = f["actions"][:], f["moved"][:], f["positions"][:]
            lo = 3 * int(shard.stem.split("-")[1])
            for k in range(len(actions)):
                env.reset(seed=episode_seed(0, lo + k))  # the episode's own objects
                _, _, cell = grid_shape(env._box, env.table_half)
                assert moved[k].tolist() == [0, 1, 2, 3]  # objects in order, each once
                picked = pos[k, :-1, :, :2][range(4), range(4)]  # object t before move t
                np.testing.assert_allclose(actions[k, :, :2], picked, atol=1e-6)
                steps = actions[k, :, 3:5] / cell  # Δw in cells
                np.testing.assert_allclose(steps, np.round(steps), atol=1e-5)
                assert np.all(np.abs(np.round(steps)).sum(axis=1) >= 1)
                np.testing.assert_allclose(pos[k, -1, :, :2], env.task.goal_positions[:, :2],
                                           atol=1e-6)  # the last frame is the goal
    finally:
        env.close()


def test_the_demonstration_collector_is_refused_where_it_cannot_work(tmp_path):
    with pytest.raises(DatasetError, match="episode_length must be at most 4"):
        generate("tabletop-rearrange", tmp_path / "a", episodes=1, num_objects=3,
                 episode_length=5, progress=False)
    with pytest.raises(DatasetError, match="block-rearrange has no demonstration collector"):
        generate("block-rearrange", tmp_path / "b", episodes=1, collector="demonstration",
                 progress=False)
    with pytest.raises(DatasetError, match="unknown collector 'x'"):
        generate("tabletop-rearrange", tmp_path / "c", episodes=1, collector="x",
                 progress=False)


def test_the_continuous_variant_is_the_env_as_it_was():
    """Tasks, random and oracle moves of tabletop-rearrange-continuous hash as tabletop-rearrange
    did before the fixed grid took its name (commit fef6d33), so its shipped graphs and rows stay
    reproducible."""
    h = hashlib.sha256()
    for n in (4, 7):
        e = make_env("tabletop-rearrange-continuous", num_objects=n, mesh_set="shapes")
        try:
            for seed in range(5):
                _, info = e.reset(seed=seed)
                for k in ("positions", "goal_positions", "mesh_ids", "colors", "yaw",
                          "constrained"):
                    h.update(np.ascontiguousarray(info[k]).tobytes())
                for t in range(3):
                    a = e.random_move_action() if t % 2 == 0 else e.oracle_action()
                    h.update(a.astype(np.float64).tobytes())
                    _, _, _, _, info = e.step(a)
                    h.update(info["positions"].tobytes())
        finally:
            e.close()
    assert h.hexdigest() == "e0482e2af6316551866822f2534c133c250b3a5554da0abd6457daf8df6b004c"
