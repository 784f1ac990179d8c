"""tabletop-rearrange-continuous on hand-made scenes: the oracle's every branch, the rules at
their exact boundaries, the defaults and the mesh pools. Expected actions are worked out here
from the scene (brute force over the 1 cm lattice), not read back from the env."""
from __future__ import annotations

import dataclasses
from functools import partial

import numpy as np
import pytest

from ha_msgs_py.errors import UsageError
from ha_sim_bridge.envs import make_env
from ha_sim_bridge.envs.meshes import SHAPE_IDS, YCB_IDS, MeshConfig
from ha_sim_bridge.envs.mujoco_scene import SceneConfig
from ha_sim_bridge.envs.tabletop import TabletopRearrangeContinuousEnv, TabletopRearrangeEnv
from ha_sim_bridge.envs.tabletop_config import (
    PAPER_MESH_MIXTURE,
    PAPER_TABLE,
    ROBOGYM_MESH_MIXTURE,
    TabletopConfig,
)

R = 0.05  # every footprint radius in these scenes
CLEAR = TabletopConfig().clearance


ENV = partial(make_env, "tabletop-rearrange-continuous", num_objects=3, mesh_set="shapes")
ENV_RESET_SEED = 0


def _scene(env, positions, goals, fit=(0.25, 0.35), constrained=(True, True, True), goal_dz=0.0):
    """Put the objects and goals by hand (x-y), every radius R; goals are raised by ``goal_dz``."""
    t = env.task
    z = t.positions[:, 2].copy()
    t.positions[:] = np.c_[np.asarray(positions, np.float64), z]
    t.goal_positions[:] = np.c_[np.asarray(goals, np.float64), z + goal_dz]
    t.constrained[:] = constrained
    env._radii = np.full(3, R)
    env._fit = (np.array(fit, np.float64) if np.ndim(fit) == 2
                else np.tile(np.array(fit, np.float64), (3, 1)))
    return t


def _pick_place(a):
    a = a.astype(np.float64)
    return a[:3], a[:3] + a[3:]


def _nearest_free(env, b, frm, avoid=(), clearance=CLEAR):
    """Brute force: the lattice point nearest ``frm`` where object b fits its box and keeps R + R +
    clearance from every other object's centre and from the goals ``avoid``."""
    hx, hy = env.table_half
    gx, gy = np.meshgrid(np.arange(-hx, hx + 1e-9, 0.01), np.arange(-hy, hy + 1e-9, 0.01))
    points = np.stack([gx.ravel(), gy.ravel()], axis=1)
    keep = np.all(np.abs(points) <= env._fit[b], axis=1)
    centres = [env.task.positions[j, :2] for j in range(3)
               if j != b] + [env.task.goal_positions[j, :2] for j in avoid]
    for c in centres:
        keep &= np.linalg.norm(points - c, axis=1) >= 2 * R + clearance
    points = points[keep]
    return points[np.argmin(np.linalg.norm(points - frm, axis=1))] if len(points) else None


# ---- the oracle ------------------------------------------------------------------------------
def test_nothing_to_do_puts_object_0_back(env):
    t = _scene(env, [(-0.2, -0.3), (0.0, 0.0), (0.2, 0.3)], [(-0.2, -0.3), (0.0, 0.0), (0.2, 0.3)])
    pick, place = _pick_place(env.oracle_action())
    np.testing.assert_allclose(pick, t.positions[0], atol=1e-6)
    np.testing.assert_allclose(place, t.positions[0], atol=1e-6)


def test_a_free_goal_is_reached_in_one_move_at_the_objects_own_height(env):
    t = _scene(env, [(-0.2, -0.3), (0.0, 0.0), (0.2, 0.3)], [(-0.2, 0.1), (0.0, 0.0), (0.2, 0.3)],
               goal_dz=0.01)
    pick, place = _pick_place(env.oracle_action())
    np.testing.assert_allclose(pick, t.positions[0], atol=1e-6)
    # z kept, not the goal's
    np.testing.assert_allclose(place, [-0.2, 0.1, t.positions[0, 2]], atol=1e-6)


def test_whether_a_goal_fits_is_judged_by_the_objects_own_box(env):
    """Object 0 fits up to x = 0.25, object 1 only to 0.1: a goal at x = 0.22 suits object 0."""
    fit = [(0.25, 0.35), (0.1, 0.1), (0.25, 0.35)]
    t = _scene(env, [(-0.2, -0.3), (0.0, 0.0), (0.2, 0.3)], [(0.22, -0.1), (0.0, 0.0), (0.2, 0.3)],
               fit=fit, goal_dz=0.01)
    pick, place = _pick_place(env.oracle_action())
    np.testing.assert_allclose(pick, t.positions[0], atol=1e-6)
    np.testing.assert_allclose(place, [0.22, -0.1, t.positions[0, 2]], atol=1e-6)


@pytest.mark.parametrize("goals, scene, status", [
    # goals off the table (no generated task has one): the env refuses the move
    ([(1.0, 0.0), (1.0, 0.2), (0.2, 0.3)], {"goal_dz": 0.01}, "out_of_workspace"),
    # a jammed table: object 1 fits nowhere, so it cannot make way for object 0's goal
    ([(0.0, 0.0), (0.0, 0.0), (0.2, 0.3)],
     {"fit": [(0.25, 0.35), (-1.0, -1.0), (0.25, 0.35)], "constrained": (True, False, True)},
     "occupied"),
])
def test_with_no_way_to_solve_the_oracle_gives_the_first_ones_literal_move(env, goals, scene,
                                                                           status):
    """The oracle then returns the literal move of the first unsatisfied object, which the env
    refuses."""
    t = _scene(env, [(-0.2, -0.3), (0.0, 0.0), (0.2, 0.3)], goals, **scene)
    a = env.oracle_action()
    pick, place = _pick_place(a)
    np.testing.assert_allclose(pick, t.positions[0], atol=1e-6)
    np.testing.assert_allclose(place, t.goal_positions[0], atol=1e-6)
    assert env.step(a)[4]["action_status"] == status


def test_a_blocked_goal_moves_the_blocker_to_the_nearest_spot_clear_of_unsatisfied_goals(env):
    """Objects 0's and 2's goals overlap object 1, so object 1 makes way, to the spot nearest it
    that keeps clear of both goals (object 2's lies 9 cm below object 1's centre)."""
    t = _scene(env, [(-0.2, -0.3), (0.0, 0.0), (0.2, 0.3)], [(0.0, 0.0), (0.0, 0.0), (0.0, -0.09)],
               constrained=(True, False, True))
    pick, place = _pick_place(env.oracle_action())
    np.testing.assert_allclose(pick, t.positions[1], atol=1e-6)
    want = _nearest_free(env, 1, t.positions[1, :2], avoid=(0, 2))
    np.testing.assert_allclose(place[:2], want, atol=1e-6)
    assert np.linalg.norm(want - t.goal_positions[2, :2]) >= 2 * R + CLEAR
    assert np.isclose(place[2], t.positions[1, 2])


def test_an_unconstrained_objects_goal_is_no_obstacle(env):
    """Object 2 is unconstrained: its goal, right beside the blocker, does not push it away."""
    t = _scene(env, [(-0.2, -0.3), (0.0, 0.0), (0.2, 0.3)], [(0.0, 0.0), (0.0, 0.0), (0.0, -0.09)],
               constrained=(True, False, False))
    _, place = _pick_place(env.oracle_action())
    want = _nearest_free(env, 1, t.positions[1, :2], avoid=(0,))
    np.testing.assert_allclose(place[:2], want, atol=1e-6)
    # a spot on object 2's goal
    assert np.linalg.norm(want - t.goal_positions[2, :2]) < 2 * R + CLEAR


def test_when_every_spot_is_on_a_goal_the_blocker_may_stand_on_one(env):
    """Object 1 may only stand in a 10 cm box at the centre: object 2's goal covers all of it,
    so the oracle falls back to spots that only avoid objects (the nearest to object 1)."""
    lattice = env._lattice()
    # the lattice point at ~(0.05, 0.05)
    edge = lattice[np.argmin(np.linalg.norm(lattice - 0.05, axis=1))]
    # object 2 cannot reach its goal either (a box off the table)
    fit = [(0.25, 0.35), tuple(edge), (-1.0, -1.0)]
    t = _scene(env, [(-0.2, -0.3), (0.2, 0.2), (0.2, -0.3)], [(0.2, 0.2), (0.2, 0.2), (0.0, 0.0)],
               fit=fit, constrained=(True, False, True))
    pick, place = _pick_place(env.oracle_action())
    np.testing.assert_allclose(pick, t.positions[1], atol=1e-6)
    want = _nearest_free(env, 1, t.positions[1, :2])
    np.testing.assert_allclose(want, edge, atol=1e-12)  # the box's corner, on its boundary
    np.testing.assert_allclose(place[:2], want, atol=1e-6)


# ---- rules at their boundaries ---------------------------------------------------------------
def test_pick_threshold_is_inclusive_and_a_miss_is_minus_1(env):
    _scene(env, [(0.0, 0.0), (0.2, 0.0), (-0.2, 0.3)], [(0.0, 0.0), (0.2, 0.0), (-0.2, 0.3)])
    thr = env.pick_threshold
    assert env.object_at(np.array([thr, 0.0, 0.0])) == 0
    assert env.object_at(np.array([0.0, thr * 1.001, 0.0])) == -1
    assert env.object_at([0.2 + thr / 2, 0, 0]) == 1


def test_the_table_box_is_inclusive_to_a_nanometre(env):
    _scene(env, [(0.0, 0.0), (0.2, 0.0), (-0.2, 0.3)], [(0.0, 0.0), (0.2, 0.0), (-0.2, 0.3)])
    fit = env._fit[0]
    assert env.fits_table(0, fit.copy())
    assert env.fits_table(0, fit + 1e-9)
    assert not env.fits_table(0, fit + 1e-8)
    assert env.fits_table(0, -fit)


def test_touching_footprints_do_not_block(env):
    _scene(env, [(0.0, 0.0), (0.1, 0.0), (-0.2, 0.3)], [(0.0, 0.0), (0.1, 0.0), (-0.2, 0.3)])
    # centre 0.1 from object 1: radii 0.05 + 0.05
    assert list(env.blockers(2, np.array([0.2, 0.0]))) == []
    assert list(env.blockers(2, np.array([0.19, 0.0]))) == [1]


def test_a_place_within_a_micrometre_is_unchanged(env):
    _scene(env, [(0.0, 0.0), (0.2, 0.0), (-0.2, 0.3)], [(0.1, 0.1), (0.2, 0.0), (-0.2, 0.3)])
    assert env._apply(np.zeros(3), np.array([1e-6, 0.0, 0.0])) == "unchanged"
    assert env._apply(np.zeros(3), np.array([2e-6, 0.0, 0.0])) == "moved"


# ---- defaults and mesh pools -----------------------------------------------------------------
def test_defaults_are_the_papers():
    e = TabletopRearrangeEnv()
    try:
        assert (e.num_objects, e.setting, e.image_size, e.horizon_factor,
                e.mesh_set) == (4, "complete", 64, 2.0,
                                "all")
        assert e.render_mode is None and e.object_scale == 1.0
        assert [len(p) for p in e._pools] == [len(YCB_IDS), len(SHAPE_IDS),
                                              len(YCB_IDS) + len(SHAPE_IDS)]
        # tasks on the fork's placement area, drawn on a table that covers it
        np.testing.assert_allclose(e.workspace_high, [0.30375, 0.29089,
                                                      2 * e.config.meshes.half_extent])
        assert e.scene.config.table_half == (0.30375, 0.4)
    finally:
        e.close()


def test_the_papers_table_is_a_placement_area_of_the_config_and_the_continuous_default():
    half = 2 * MeshConfig().half_extent
    paper = TabletopRearrangeEnv(config=TabletopConfig(placement_area=PAPER_TABLE))
    continuous = TabletopRearrangeContinuousEnv()
    try:
        for e in (paper, continuous):
            np.testing.assert_allclose(e.workspace_high, [0.3, 0.4, half])
            assert e.scene.config == SceneConfig()  # drawn and framed as before the fork's area
    finally:
        paper.close()
        continuous.close()
    for bad in ((0.6,), (0.6, -0.8), (0.6, float("nan"))):
        with pytest.raises(UsageError, match="placement_area"):
            TabletopConfig(placement_area=bad)
    rendering = TabletopRearrangeEnv(render_mode="rgb_array", mesh_set="shapes")
    try:
        rendering.reset(seed=0)
        assert rendering.render().shape == (64, 64, 3)
    finally:
        rendering.close()


def test_the_default_draws_every_object_uniformly_from_the_94_meshes():
    """The paper (App. D): objects uniformly sampled from 94 meshes, not robogym's pool mixture."""
    assert TabletopConfig().mesh_mixture == PAPER_MESH_MIXTURE == (0.0, 0.0, 1.0)
    e = TabletopRearrangeEnv(num_objects=6, mesh_set="all")
    try:
        e.reset(seed=0)
        draws = np.concatenate([e._draw_meshes() for _ in range(3000)])
    finally:
        e.close()
    counts = np.bincount(draws, minlength=94)
    assert counts.size == 94 and counts.min() > 0
    # 18,000 draws over 94 ids: about 191 each, binomial sd about 14
    assert counts.std() < 25
    shapes = np.isin(draws, SHAPE_IDS).mean()
    # 16 / 94 = 0.17; robogym's mixture gives about 0.38
    assert abs(shapes - len(SHAPE_IDS) / 94) < 0.01


def test_mesh_pools_are_drawn_with_the_mixture():
    """mesh_set="all" picks the YCB / shapes / mixed pool with p = mesh_mixture (robogym's 0.3 /
    0.3 / 0.4)."""
    assert ROBOGYM_MESH_MIXTURE == (0.3, 0.3, 0.4)
    e = TabletopRearrangeEnv(num_objects=6, mesh_set="all",
                             config=TabletopConfig(mesh_mixture=ROBOGYM_MESH_MIXTURE))
    try:
        e.reset(seed=0)
        ycb, shapes = set(YCB_IDS), set(SHAPE_IDS)
        counts = np.zeros(3)
        for _ in range(1500):
            ids = set(e._draw_meshes().tolist())
            counts[0 if ids <= ycb else 1 if ids <= shapes else 2] += 1
    finally:
        e.close()
    # a mixed-pool draw of 6 can fall inside one set (about 0.4 * (78/94)^6 = 13% of all draws go
    # to YCB)
    p_mixed_ycb = (len(ycb) / (len(ycb) + len(shapes))) ** 6
    p_mixed_shapes = (len(shapes) / (len(ycb) + len(shapes))) ** 6
    want = np.array([0.3 + 0.4 * p_mixed_ycb, 0.3 + 0.4 * p_mixed_shapes,
                     0.4 * (1 - p_mixed_ycb - p_mixed_shapes)])
    np.testing.assert_allclose(counts / counts.sum(), want, atol=0.04)


@pytest.mark.parametrize("mixture",
                         [(0.5, 0.6, -0.1), (0.2, 0.2, 0.2), (0.5, 0.5), (0.5, 0.5, 0.0, 0.0),
                          (None, 0.5, 0.5)])
def test_bad_mesh_mixtures_are_refused(mixture):
    with pytest.raises(UsageError) as err:
        TabletopRearrangeEnv(config=TabletopConfig(mesh_mixture=mixture))
    assert str(err.value) == f"mesh_mixture must be 3 probabilities summing to 1, got {mixture}"


def test_a_zero_probability_pool_is_allowed_and_never_drawn():
    e = TabletopRearrangeEnv(num_objects=2, config=TabletopConfig(mesh_mixture=(0.0, 1.0, 0.0)))
    try:
        e.reset(seed=0)
        assert all(set(e._draw_meshes().tolist()) <= set(SHAPE_IDS) for _ in range(50))
    finally:
        e.close()
    ycb_only = TabletopRearrangeEnv(num_objects=2, mesh_set="ycb",
                                    # unused: one pool
                                    config=TabletopConfig(mesh_mixture=(0.5, 0.6, -0.1)))
    try:
        assert ycb_only._pools == [tuple(YCB_IDS)] or [list(p)
                                                       for p in ycb_only._pools] == [list(YCB_IDS)]
    finally:
        ycb_only.close()


def test_close_is_safe_before_the_scene_exists_and_closes_it_after(monkeypatch):
    e = TabletopRearrangeEnv.__new__(TabletopRearrangeEnv)
    e.close()  # __init__ failed before the scene: nothing to close, no error
    e = TabletopRearrangeEnv(num_objects=2, mesh_set="shapes")
    closed, real = [], e.scene.close
    monkeypatch.setattr(e.scene, "close", lambda: (closed.append(True), real()))
    e.close()
    assert closed == [True]


def test_made_room_keeps_the_clearance_from_other_objects(env):
    """Object 2 moves to 10.2 cm from the spot the blocker takes when object 2 is far: enough for
    the two radii, not for the clearance as well, so the blocker goes elsewhere."""
    _scene(env, [(-0.2, -0.3), (0.0, 0.0), (0.2, 0.3)], [(0.0, 0.0), (0.0, 0.0), (0.2, 0.3)],
           constrained=(True, False, False))
    alone = _nearest_free(env, 1, np.zeros(2), avoid=(0,))
    _, place = _pick_place(env.oracle_action())
    np.testing.assert_allclose(place[:2], alone, atol=1e-6)
    t = _scene(env, [(-0.2, -0.3), (0.0, 0.0), tuple(alone - [0.0, 0.102])],
               [(0.0, 0.0), (0.0, 0.0), (0.2, 0.3)], constrained=(True, False, False))
    _, place = _pick_place(env.oracle_action())
    want = _nearest_free(env, 1, t.positions[1, :2], avoid=(0,))
    np.testing.assert_allclose(place[:2], want, atol=1e-6)
    assert not np.allclose(want, alone, atol=1e-6)


def test_yaw_is_uniform_over_the_full_turn():
    e = TabletopRearrangeEnv(num_objects=4, mesh_set="shapes")
    try:
        yaw = np.concatenate([e.reset(seed=s)[1]["yaw"] for s in range(150)])
    finally:
        e.close()
    assert yaw.min() >= 0.0 and yaw.max() < 2 * np.pi
    assert yaw.min() < 0.1 and yaw.max() > 2 * np.pi - 0.1
    assert abs(yaw.mean() - np.pi) < 0.25


def test_the_scene_is_drawn_with_the_configured_look():
    look = SceneConfig(table_rgb=(0.9, 0.1, 0.1), floor_rgb=(0.0, 0.0, 0.6))
    e = TabletopRearrangeEnv(num_objects=1, mesh_set="shapes", render_mode="rgb_array",
                             config=TabletopConfig(scene=look))
    try:
        assert e.scene.config == dataclasses.replace(look, table_half=(0.30375, 0.4))
        e.reset(seed=0)
        image = e.render().astype(np.float64) / 255.0
        corner = image[0, 0]  # the floor beyond the table's short side
        middle = np.median(image[8:56, 16:48].reshape(-1, 3), axis=0)  # mostly table
        assert corner[2] > corner[0] + 0.2  # blue floor
        assert middle[0] > middle[1] + 0.3  # red table
    finally:
        e.close()


# ---- rendering at the fork's 256 px ----------------------------------------------------------
def test_the_grid_env_renders_at_four_times_its_image_and_area_resizes_it():
    """The fork renders 256 x 256 for its 64 x 64 images: each pixel is the rounded mean of a
    4 x 4 block of the large render and its label the block's most common one."""
    small = TabletopRearrangeEnv(num_objects=5, image_size=16, mesh_set="shapes")
    big = TabletopRearrangeEnv(num_objects=5, image_size=64, mesh_set="shapes",
                               config=TabletopConfig(render_scale=1))
    try:
        assert small.scene.supersample == 4 and big.scene.supersample == 1
        small.reset(seed=3)
        big.reset(seed=3)
        np.testing.assert_array_equal(small.task.positions, big.task.positions)
        visible = np.ones(5, bool)
        rgb, seg = small.scene.render(small.task.positions, small._yaw, visible)
        rgb4, seg4 = big.scene.render(big.task.positions, big._yaw, visible)
    finally:
        small.close()
        big.close()
    blocks = rgb4.astype(np.float64).reshape(16, 4, 16, 4, 3)
    np.testing.assert_array_equal(rgb, np.floor(blocks.mean(axis=(1, 3)) + 0.5).astype(np.uint8))
    labels = seg4.reshape(16, 4, 16, 4).swapaxes(1, 2).reshape(16, 16, 16)
    for r in range(16):
        for c in range(16):
            values, counts = np.unique(labels[r, c], return_counts=True)
            top = values[counts == counts.max()]
            assert seg[r, c] == (top[top >= 0].min() if (top >= 0).any() else -1)
    assert (seg >= 0).any() and set(np.unique(seg)) <= set(range(-1, 5))


def test_the_continuous_env_renders_at_its_image_size():
    e = TabletopRearrangeContinuousEnv(num_objects=2, mesh_set="shapes")
    try:
        assert e.scene.supersample == 1
    finally:
        e.close()
    for bad in (0, 9, 2.0):
        with pytest.raises(UsageError, match="render_scale"):
            TabletopConfig(render_scale=bad)
