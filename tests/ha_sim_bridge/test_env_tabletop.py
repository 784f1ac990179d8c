"""tabletop-rearrange-continuous (circle footprints; the grid env's rules are in
test_env_tabletop_grid.py): meshes, placement, rules, rendering, check_env and the oracle."""
import warnings
from functools import partial

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ha_sim_bridge.envs import InvalidActionError, make_env
from ha_sim_bridge.envs.meshes import (
    MESH_NAMES,
    NUM_MESHES,
    SHAPE_IDS,
    YCB_IDS,
    YCB_NAMES,
    MeshConfig,
    MeshLibrary,
    mesh_id,
)
from ha_sim_bridge.envs.tabletop_config import COLORS, TabletopConfig


def _env(n=4, **kw):
    return make_env("tabletop-rearrange-continuous", num_objects=n,
                    mesh_set=kw.pop("mesh_set", "shapes"), **kw)


ENV = partial(_env, 4)


def _arrange(env, seed, names, xy):
    """Reset, then put object i (mesh ``names[i]``'s radius) at ``xy[i]``; rules only, no
    render."""
    env.reset(seed=seed)
    lib = env.library
    env._radii = np.array([lib.get(mesh_id(m)).radius for m in names])
    env._fit = env.table_half - np.array([lib.get(mesh_id(m)).footprint_half_extents(a)
                                          for m, a in zip(names, env._yaw)])
    env.task.positions[:, :2] = xy


def _pairwise_clear(a, ra, b, rb, same):
    d = np.linalg.norm(a[:, None, :2] - b[None, :, :2], axis=2)
    need = ra[:, None] + rb[None, :]
    if same:
        np.fill_diagonal(d, np.inf)
    return np.all(d >= need)


def test_mesh_library_ids_and_normalisation():
    assert NUM_MESHES == 94 and len(set(MESH_NAMES)) == 94
    assert len(YCB_IDS) == 78 and len(SHAPE_IDS) == 16 and "027_skillet" not in YCB_NAMES
    assert mesh_id("025_mug") == 21 and mesh_id("cube") == 78 + 2
    lib = MeshLibrary()
    for i in SHAPE_IDS:
        m = lib.get(i)
        assert np.isclose(m.half_extents.max(),
                          0.05) and np.allclose(m.vertices.min(0), -m.vertices.max(0))
    with pytest.raises(ValueError):
        lib.get(94)
    with pytest.raises(ValueError):
        _env(4, mesh_set="blocks")


def test_check_env_clean():
    e = gym.make("HA/TabletopRearrange-v0", num_objects=3, mesh_set="shapes",
                 render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(e)
    e.close()


def test_same_seed_same_images_and_steps():
    a, b = _env(5), _env(5)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    assert np.array_equal(oa["image"], ob["image"]) and np.array_equal(oa["goal"], ob["goal"])
    for _ in range(4):
        oa, *_, ia = a.step(a.random_move_action())
        ob, *_, ib = b.step(b.random_move_action())
        assert np.array_equal(oa["image"],
                              ob["image"]) and np.array_equal(ia["positions"], ib["positions"])
    oc, _ = b.reset(seed=4)
    assert not np.array_equal(oa["image"], oc["image"])
    a.close()
    b.close()


@pytest.mark.parametrize("n,setting", [(4, "complete"), (7, "partial"), (10, "complete")])
def test_sampled_starts_and_goals_do_not_overlap(n, setting):
    e = _env(n, setting=setting, mesh_set="all")
    for seed in range(6):
        _, info = e.reset(seed=seed)
        p, g, r = info["positions"], info["goal_positions"], info["radii"].astype(np.float64)
        assert _pairwise_clear(p, r, p, r, True) and _pairwise_clear(g, r, g, r, True)
        assert _pairwise_clear(p, r, g, r, False)  # no goal touches any initial footprint
        assert np.all(np.abs(p[:, :2])
                      <= e._fit + 1e-9) and np.all(np.abs(g[:, :2]) <= e._fit + 1e-9)
        assert np.array_equal(p[:, 2], g[:, 2])
        assert info["min_steps"] == info["num_constraints"] - info["num_satisfied"] > 0
        assert set(map(tuple, info["colors"])) <= set(map(tuple, COLORS.astype(np.float32)))
    e.close()


def test_pick_threshold(env):
    _arrange(env, 0, ["sphere"] * 4, [[-0.2, -0.3], [0.2, -0.3], [-0.2, 0.3], [0.2, 0.3]])
    target = np.array([0.0, 0.0, 0.05])
    _, _, _, _, info = env.step(env.make_action([-0.2 + 0.051, -0.3, 0.05], target))
    assert (info["action_status"] == "missed"
            and np.allclose(info["positions"][0, :2], [-0.2, -0.3]))
    _, _, _, _, info = env.step(env.make_action([-0.2 + 0.035, -0.3 + 0.035, 0.3], target))
    assert (info["action_status"] == "moved"
            and np.allclose(info["positions"][0, :2], 0.0, atol=1e-6))
    assert np.isclose(info["positions"][0, 2], env.task.goal_positions[0, 2])  # z is kept


def test_occupied_and_off_table_are_noops(env):
    _arrange(env, 1, ["sphere", "cube", "sphere", "sphere"],
             [[0.0, 0.0], [0.2, 0.0], [-0.2, 0.3], [0.2, 0.3]])
    before = env.task.positions.copy()
    r = env._radii
    steps = env._steps
    # sphere 0 next to the cube, footprints just overlapping: occupied
    _, _, _, _, info = env.step(env.make_action(before[0], [0.2 - r[0] - r[1] + 0.002, 0.0, 0]))
    assert info["action_status"] == "occupied" and np.array_equal(env.task.positions, before)
    # just clear of it: allowed
    _, _, _, _, info = env.step(env.make_action(before[0], [0.2 - r[0] - r[1] - 0.002, 0.0, 0]))
    assert info["action_status"] == "moved"
    before = env.task.positions.copy()
    # centre on the table but footprint over the edge, and a point off the table
    for x in (0.3 - r[0] + 0.002, 0.45):
        _, _, _, _, info = env.step(env.make_action(before[0], [x, -0.2, 0]))
        assert (info["action_status"] == "out_of_workspace"
                and np.array_equal(env.task.positions, before))
    _, _, _, _, info = env.step(env.make_action(before[0], before[0]))
    assert info["action_status"] == "unchanged" and info["steps"] == steps + 5


def test_invalid_actions_raise_and_leave_state(env):
    obs, info = env.reset(seed=2)
    for bad in ([np.nan] * 6, [0.0] * 5, [np.inf, 0, 0, 0, 0, 0], "abc", [[0.0] * 6]):
        with pytest.raises(InvalidActionError):
            env.step(bad)
    obs2, _, _, _, info2 = env.step(env.make_action([9, 9, 0], [9, 9, 0]))  # a legal no-op
    assert np.array_equal(info2["positions"], info["positions"]) and info2["steps"] == 1
    assert np.array_equal(obs2["image"], obs["image"]) and info2["action_status"] == "missed"


def test_segmentation_matches_objects(env):
    for seed in range(3):
        _, info = env.reset(seed=seed)
        seg = info["segmentation"]
        assert seg.shape == (64, 64) and set(np.unique(seg)) <= {-1, 0, 1, 2, 3}
        px = env.scene.world_to_pixel(info["positions"])
        for i in range(4):
            rows, cols = np.nonzero(seg == i)
            assert len(rows) >= 4
            assert np.hypot(rows.mean() + 0.5 - px[i, 0], cols.mean() + 0.5 - px[i, 1]) < 1.5
        assert (seg == -1).mean() > 0.5  # table and floor are background
    p = _env(6, setting="partial")
    _, info = p.reset(seed=5)
    shown = set(np.unique(info["goal_segmentation"])) - {-1}
    assert shown == set(np.flatnonzero(info["constrained"]).tolist())
    p.close()


@pytest.mark.parametrize("n", [10, 12])
def test_many_objects_scale_and_solve(n):
    e = _env(n, mesh_set="all")
    assert np.isclose(e.object_scale, min(1.0, (10 / n) ** 0.5))
    for seed in range(2):
        _, info = e.reset(seed=seed)
        radii = np.array([e.library.get(m).radius for m in info["mesh_ids"]]) * e.object_scale
        assert np.allclose(info["radii"], radii, atol=1e-6)
        for _ in range(info["horizon"]):
            _, _, term, trunc, info = e.step(e.oracle_action())
            if term or trunc:
                break
        assert info["fractional_success"] == 1.0 and info["steps"] == info["min_steps"]
    e.close()


def test_oracle_solves_five_objects_even_after_random_moves():
    e = _env(5, mesh_set="all")
    _, info = e.reset(seed=11)
    for _ in range(info["min_steps"]):
        _, _, term, _, info = e.step(e.oracle_action())
    assert term and info["fractional_success"] == 1.0 and info["is_success"]
    # from a scrambled state with objects on one another's goals the oracle moves blockers away
    for seed in range(5):
        e.reset(seed=seed)
        t = e.task
        t.positions[0, :2], t.positions[1, :2] = t.goal_positions[1, :2], t.goal_positions[0, :2]
        statuses = []
        for _ in range(20):
            _, _, term, _, info = e.step(e.oracle_action())
            statuses.append(info["action_status"])
            if term:
                break
        assert term and set(statuses) == {"moved"}
    e.close()


def test_ycb_meshes_cache_and_render(tmp_path):
    cfg = TabletopConfig(meshes=MeshConfig(cache_dir=str(tmp_path)))
    e = _env(6, mesh_set="ycb", config=cfg)  # decimates all 78 scans into tmp_path (a few s)
    files = sorted(tmp_path.iterdir())
    assert len(files) == 78 and all(f.suffix == ".npz" for f in files)
    _, info = e.reset(seed=0)
    assert np.all(info["mesh_ids"] < 78) and len(set(np.unique(info["segmentation"])) - {-1}) == 6
    fresh = MeshLibrary(cfg.meshes)
    a = fresh.get(21)  # from the cache
    assert np.array_equal(a.vertices, e.library.get(21).vertices) and len(a.faces) <= 800
    fresh.cache_path(YCB_NAMES[0]).write_bytes(b"not a zip")  # a damaged entry is rebuilt
    assert np.allclose(MeshLibrary(cfg.meshes).get(0).vertices, e.library.get(0).vertices)
    e.close()


def test_random_moves_pick_near_the_centre_and_place_anywhere_free(env):
    """Dataset moves: a pick within pick_jitter of the object's centre (both signs, z unchanged),
    a place at a free spot spread over the whole table, and every move succeeds."""
    j, offsets, places = env.config.pick_jitter, [], []
    for seed in range(6):
        _, info = env.reset(seed=seed)
        for _ in range(6):
            before = env.task.positions.copy()
            a = env.random_move_action()
            pick, place = a[:3].astype(np.float64), (a[:3] + a[3:]).astype(np.float64)
            i = int(np.argmin(np.linalg.norm(before[:, :2] - pick[:2], axis=1)))
            offsets.append(pick - before[i])
            places.append(place[:2])
            _, _, _, _, info = env.step(a)
            assert info["action_status"] == "moved"
            # i went where it was sent
            assert np.allclose(env.task.positions[i, :2], place[:2], atol=1e-6)
            assert abs(place[2] - before[i, 2]) < 1e-6
    offsets, places = np.array(offsets), np.array(places)
    assert np.all(np.abs(offsets[:, :2]) <= j + 1e-6) and np.all(np.abs(offsets[:, 2]) < 1e-6)
    assert (offsets[:,
                    :2] > 0.002).any(axis=0).all() and (offsets[:, :2] < -0.002).any(axis=0).all()
    hx, hy = env.table_half
    assert places[:, 0].min() < -hx / 3 and places[:, 0].max() > hx / 3  # spread over the table
    assert places[:, 1].min() < -hy / 3 and places[:, 1].max() > hy / 3
    assert len({tuple(np.round(p, 4)) for p in places}) == len(places)  # a new spot each time
    on_lattice = np.all(np.abs(places * 100 - np.round(places * 100)) < 1e-4, axis=1)
    # uniform spots; the 1 cm lattice is only the crowded table's fallback
    assert not on_lattice.any()
