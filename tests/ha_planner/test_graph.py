"""Alg. 1 on hand-made entity sets with known answers, and the graph file format."""
import json

import numpy as np
import pytest

from ha_lab.eval.synthetic import GridWorld
from ha_msgs_py.entities import Entities
from ha_planner.action_model import (
    RIDGE_GRID,
    apply_node_map,
    fit_node_maps,
    loo_ridge,
    node_bounds,
)
from ha_planner.build import (
    GraphConfig,
    bind,
    build_graph_from_arrays,
    cluster,
    create_edge,
    isolate,
)
from ha_planner.graph import GraphError
from ha_planner.graph_files import GraphFileError, load_graph, save_graph
from ha_planner.preconditions import PreconditionCounts


def test_isolate_picks_the_entity_that_changed_most():
    s_t = np.array([[[1, 0, 0], [0, 1, 0], [0, 0, 0]], [[1, 0, 0], [0, 1, 0], [0, 0, 0]]],
                   np.float32)
    s_t1 = s_t.copy()
    s_t1[0, 1] = [0, 0, 1]  # slot 1 moved in transition 0
    s_t1[1, 0] = [1, 0.1, 0]  # slot 0 nudged in transition 1; slot 2 stays an empty (zero) slot
    k, d = isolate(s_t, s_t1, "cosine")
    assert k.tolist() == [1, 0]
    assert d[0] == pytest.approx(1.0) and 0 < d[1] < 0.01


def test_cluster_and_bind_on_repeated_masks():
    w = GridWorld(grid=2, tokens=4)
    states = w.masks[[0, 1, 1, 3, 0, 3]]
    res = cluster(states, GraphConfig(num_clusters=30))
    assert len(res.centroids) == 3  # three distinct masks: three nodes, not thirty
    nodes, dist = bind(w.masks[[3, 0, 1]], res.centroids, "cosine")
    assert np.array_equal(res.centroids[nodes], w.masks[[3, 0, 1]])
    assert dist == pytest.approx(0.0, abs=1e-6)
    # a half-strength mask of cell 1 still binds to cell 1 under cosine (Table 6's bind metric)
    nodes, _ = bind(0.5 * w.masks[[1]], res.centroids, "cosine")
    assert np.array_equal(res.centroids[nodes[0]], w.masks[1])


def test_create_edge_overwrites_in_buffer_order_and_counts():
    src = np.array([0, 1, 0, 0])
    dst = np.array([1, 2, 1, 2])
    actions = np.arange(24, dtype=np.float32).reshape(4, 6)
    e = create_edge(src, dst, actions, num_nodes=3)
    pairs = list(zip(e["edge_src"].tolist(), e["edge_dst"].tolist()))
    assert pairs == [(0, 1), (0, 2), (1, 2)]
    assert np.array_equal(e["edge_action"][0], actions[2])  # the later (0, 1) transition wins
    assert np.allclose(e["edge_action_mean"][0], (actions[0] + actions[2]) / 2)
    assert e["edge_count"].tolist() == [2, 1, 1]


def test_precondition_counts_are_a_running_intersection():
    pc = PreconditionCounts(4)
    pc.update(np.array([3, 3]), np.array([[0, 1, -1], [0, 2, 2]]))
    assert pc.co.shape == (4, 4)
    pc.update(np.array([3]), np.array([[1, 0, -1]]))
    pre = pc.result(1.0)
    assert np.flatnonzero(pre[3]).tolist() == [0]  # node 0 was present at all three arrivals
    assert np.flatnonzero(pc.result(0.6)[3]).tolist() == [0, 1]  # node 1 at two of three
    assert not pre[:3].any()  # never a destination: no precondition
    assert pc.co.shape == (4, 4)  # memory does not grow with transitions


def test_preconditions_on_a_small_stacking_case(stack_world):
    w, g = stack_world
    node = {int(np.argmax(w.masks @ g.centroids[n])): n for n in range(g.num_nodes)}
    assert g.num_nodes == 6  # the top row of the grid is never used
    for q in range(3):
        # arriving on top of column q always had a block at the bottom of column q ...
        assert np.flatnonzero(g.precondition[node[3 + q]]).tolist() == [node[q]]
        # ... while the table needs nothing
        assert not g.precondition[node[q]].any()
    assert g.statistics()["precondition_sizes"] == {0: 3, 1: 3}


def test_grid_graph_has_every_cell_pair_and_isolates_exactly():
    w = GridWorld()
    ent, actions, moved = w.videos(300, 4, seed=1)
    g = build_graph_from_arrays(ent, actions, GraphConfig(), moved=moved, slot_is_object=True)
    assert g.num_nodes == 16 and g.meta.isolate_accuracy == 1.0
    assert g.num_edges == 16 * 15 and not g.precondition.any()
    # an edge's pick point lies on its source cell, its place point on its destination cell
    cell = {int(n): int(np.argmax(g.centroids[n] @ w.masks.T)) for n in range(16)}
    for e in range(0, g.num_edges, 17):
        a = g.edge_action[e]
        assert np.linalg.norm(a[:2] - w.cells[cell[int(g.edge_src[e])], :2]) <= 0.015
        assert np.linalg.norm(a[:2] + a[3:5] - w.cells[cell[int(g.edge_dst[e])], :2]) <= 1e-5


def test_node_maps_are_exact_for_a_linear_relation():
    rng = np.random.default_rng(0)
    s = rng.normal(size=(300, 4))
    labels = (s[:, 0] > 0).astype(int)
    points = s[:, :3] @ np.diag([0.3, 0.4, 0.0]) + np.array([0.0, 0.0, 0.04])
    maps = fit_node_maps(labels, s, points, 3, ridge=1e-6)
    assert apply_node_map(maps, labels[:5], s[:5]) == pytest.approx(points[:5], abs=1e-4)
    assert np.all(maps[2] == 0)  # a node without samples


def test_leave_one_out_keeps_a_slope_only_where_it_predicts():
    """Node 0's points follow its states; node 1's are noise around a point, which the chosen
    ridge flattens to the mean point (a fixed small ridge fits the noise instead)."""
    rng = np.random.default_rng(1)
    s = rng.normal(size=(400, 12))
    labels = np.repeat([0, 1], 200)
    noise = 0.3 + 0.001 * rng.normal(size=(400, 3))
    points = np.where(labels[:, None] == 0, s[:, :3] * 0.1, noise)
    chosen = fit_node_maps(labels, s, points, 2)
    fixed = fit_node_maps(labels, s, points, 2, ridge=1e-3)
    assert np.abs(chosen[0, :, :-1]).max() > 0.05  # node 0 keeps its slope
    assert np.all(chosen[1, :, :-1] == 0)  # node 1: its mean point
    np.testing.assert_allclose(chosen[1, :, -1], points[200:].mean(0), atol=1e-6)
    assert np.abs(fixed[1, :, :-1]).max() > 0
    ridge, errors = loo_ridge(s[200:], points[200:])
    assert ridge == np.inf and errors.argmin() == len(errors) - 1
    assert np.isfinite(loo_ridge(s[:200], points[:200])[0])


def test_node_bounds_are_per_axis_quantiles():
    labels = np.r_[np.zeros(100, int), np.ones(3, int)]
    points = np.zeros((103, 3))
    points[:100, 0] = np.arange(100) / 100
    points[100:] = [[1, 2, 3], [2, 3, 4], [3, 4, 5]]
    b = node_bounds(labels, points, 3, 0.02)
    # nearest ranks rounded outwards: floor(0.02 * 99) = 1 and ceil(0.98 * 99) = 98
    assert b[0, 0, 0] == pytest.approx(0.01, abs=1e-6)
    assert b[0, 1, 0] == pytest.approx(0.98, abs=1e-6)
    np.testing.assert_array_equal(b[1], [[1, 2, 3], [3, 4, 5]])
    np.testing.assert_array_equal(b[2], 0)  # a node without points
    held = apply_node_map(np.zeros((3, 3, 4)), np.array([0]), np.zeros((1, 3)), b)
    np.testing.assert_allclose(held, [[0.01, 0, 0]], atol=1e-7)


def test_save_load_round_trip(tmp_path):
    w = GridWorld()
    ent, actions, moved = w.videos(100, 4)
    g = build_graph_from_arrays(ent, actions, GraphConfig(), moved=moved, slot_is_object=True,
                                meta={"env": "synthetic"})
    save_graph(g, tmp_path / "g")
    h = load_graph(tmp_path / "g")
    for name, arr in g.arrays().items():
        assert np.array_equal(arr, getattr(h, name)), name
    assert h.meta == g.meta and h.meta.env == "synthetic"
    assert h.has_edge(g.edge_src[:3], g.edge_dst[:3]).all()


def test_corrupt_or_mismatched_files_raise_clear_errors(tmp_path):
    w = GridWorld()
    ent, actions, _ = w.videos(50, 4)
    g = build_graph_from_arrays(ent, actions, GraphConfig())
    root = save_graph(g, tmp_path / "g")
    npz = root / "graph.npz"
    data = npz.read_bytes()
    npz.write_bytes(data[: len(data) // 2])
    with pytest.raises(GraphFileError, match="checksum"):
        load_graph(root)
    doc = json.loads((root / "graph.json").read_text())
    npz.write_bytes(b"not a zip file")
    doc["npz_sha256"] = __import__("hashlib").sha256(b"not a zip file").hexdigest()
    (root / "graph.json").write_text(json.dumps(doc))
    with pytest.raises(GraphFileError, match="corrupt"):
        load_graph(root)
    doc["version"] = 99
    (root / "graph.json").write_text(json.dumps(doc))
    with pytest.raises(GraphFileError, match="version"):
        load_graph(root)
    (root / "graph.json").write_text("{not json")
    with pytest.raises(GraphFileError, match="corrupt"):
        load_graph(root)
    with pytest.raises(GraphFileError, match="does not exist"):
        load_graph(tmp_path / "missing")
    assert issubclass(GraphFileError, ValueError)


def test_inconsistent_graph_is_rejected():
    w = GridWorld()
    ent, actions, _ = w.videos(50, 4)
    g = build_graph_from_arrays(ent, actions, GraphConfig())
    arrays = g.arrays()
    arrays["edge_dst"] = arrays["edge_dst"].copy()
    arrays["edge_dst"][0] = g.num_nodes + 5
    with pytest.raises(GraphError, match="outside"):
        type(g)(**arrays, meta=g.meta)
    arrays = g.arrays()
    arrays["node_radius"] = arrays["node_radius"][:-1]
    with pytest.raises(GraphError, match="dimension"):
        type(g)(**arrays, meta=g.meta)


def test_entities_shape_errors_are_clear():
    ent = Entities(np.zeros((3, 2, 3)), np.zeros((3, 2, 2)), np.zeros((3, 2, 4)))
    with pytest.raises(ValueError, match="videos"):
        build_graph_from_arrays(ent, np.zeros((3, 1, 6)), GraphConfig())


def test_build_binds_with_table6_bind_metric_not_the_cluster_metric(monkeypatch):
    """Alg. 1 l.9 binds every state (and Alg. 1's context pass every context entity) with Table 6's
    bind metric."""
    from ha_planner import build as build_module
    from ha_planner.kmeans import nearest

    calls = []
    real_bind = build_module.bind
    monkeypatch.setattr(build_module, "bind",
                        lambda s, c, m: calls.append(m) or real_bind(s, c, m))
    ent, actions, moved = GridWorld().videos(60, 3, noise=0.2, seed=4)
    g = build_graph_from_arrays(ent, actions, GraphConfig(num_clusters=16), moved=moved,
                                slot_is_object=True)
    assert calls and set(calls) == {"cosine"} and g.meta.cluster_metric == "iou"
    labels, _ = nearest(g.sample_states.astype(np.float32), g.centroids, "cosine")
    assert np.array_equal(labels, g.sample_labels)
    calls.clear()
    build_graph_from_arrays(ent, actions, GraphConfig(num_clusters=16, bind_metric="sqeuclidean"),
                            moved=moved)
    assert set(calls) == {"sqeuclidean"}


def test_transitions_where_nothing_moved_are_not_isolated_into_edges():
    """A missed pick changes no entity: Alg. 1 keeps no edge for it (it would be a self-loop of
    noise)."""
    w = GridWorld()
    ent, actions, moved = w.videos(40, 3, seed=5)
    # episodes 0..9: the first action missed, so frame 1 repeats frame 0 (and the rest shifts by
    # one)
    z, s, attn = ent.z.copy(), ent.s.copy(), ent.attn.copy()
    for a in (z, s, attn):
        a[:10, 1:] = a[:10, :-1].copy()
    still = Entities(z, s, attn)
    g = build_graph_from_arrays(still, actions, GraphConfig(num_clusters=16), slot_is_object=True)
    total = 40 * 4
    assert g.meta.transitions == total and g.meta.transitions_unchanged == 10
    assert g.meta.transitions_used == total - 10 and int(g.edge_count.sum()) == total - 10
    assert not np.any(g.edge_src == g.edge_dst)


def test_loo_errors_are_those_of_refitting_without_each_sample():
    """Every candidate's error against a brute-force leave-one-out (the ridge scale is the whole
    set's, as in the fit)."""
    rng = np.random.default_rng(3)
    x = rng.normal(size=(30, 5))
    y = x[:, :3] @ rng.normal(size=(3, 3)) + 0.2 * rng.normal(size=(30, 3)) + 1.5
    _, errors = loo_ridge(x, y)
    xc_all = x - x.mean(0)
    scale = np.trace(xc_all.T @ xc_all) / x.shape[1]
    brute = []
    for r in (*RIDGE_GRID, np.inf):
        err = 0.0
        for i in range(len(x)):
            keep = np.arange(len(x)) != i
            mx, my = x[keep].mean(0), y[keep].mean(0)
            if np.isinf(r):
                pred = my
            else:
                xc = x[keep] - mx
                w = np.linalg.solve(xc.T @ xc + r * scale * np.eye(5), xc.T @ (y[keep] - my))
                pred = my + (x[i] - mx) @ w
            err += np.sum((y[i] - pred) ** 2)
        brute.append(err / len(x))
    np.testing.assert_allclose(errors, brute, rtol=1e-9)


def test_a_fixed_ridge_fit_is_the_closed_form_one():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(60, 4)) * [1.0, 2.0, 0.5, 3.0]
    y = x[:, :3] * 0.1 + rng.normal(size=(60, 3)) * 0.05
    maps = fit_node_maps(np.zeros(60, int), x, y, 1, ridge=0.5)
    xc, yc = x - x.mean(0), y - y.mean(0)
    lam = 0.5 * np.trace(xc.T @ xc) / 4
    w = np.linalg.solve(xc.T @ xc + lam * np.eye(4), xc.T @ yc)
    np.testing.assert_allclose(maps[0, :, :-1], w.T, atol=1e-6)
    np.testing.assert_allclose(maps[0, :, -1], y.mean(0) - x.mean(0) @ w, atol=1e-6)


def test_a_large_node_is_fitted_on_a_seeded_subset_without_repeats():
    rng = np.random.default_rng(6)
    x = rng.normal(size=(200, 4))
    y = x[:, :3] + rng.normal(size=(200, 3))
    labels = np.zeros(200, int)
    sub = np.random.default_rng(7).choice(np.arange(200), size=50, replace=False)
    want = fit_node_maps(labels[sub], x[sub], y[sub], 1, ridge=1e-3)
    got = fit_node_maps(labels, x, y, 1, ridge=1e-3, max_samples=50, seed=7)
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert not np.allclose(got, fit_node_maps(labels, x, y, 1, ridge=1e-3, max_samples=50,
                                              seed=8))
    np.testing.assert_allclose(fit_node_maps(labels, x, y, 1, ridge=1e-3, max_samples=200),
                               fit_node_maps(labels, x, y, 1, ridge=1e-3), atol=1e-6)


def test_only_the_optional_arrays_may_be_absent():
    import dataclasses

    from ha_planner.graph import GraphError

    g = build_graph_from_arrays(*GridWorld().videos(20, 3)[:2], GraphConfig(),
                                slot_is_object=True)
    assert g.node_place_bounds is not None
    older = dataclasses.replace(g, node_pick_bounds=None, node_place_bounds=None)
    assert "node_place_bounds" not in older.arrays()
    with pytest.raises(GraphError, match="edge_action_mean is missing"):
        dataclasses.replace(g, edge_action_mean=None)
    flipped = g.node_place_bounds[:, ::-1].copy()
    flipped[:, 0] += 1.0
    with pytest.raises(GraphError, match="low corner above its high corner"):
        dataclasses.replace(g, node_place_bounds=flipped)
