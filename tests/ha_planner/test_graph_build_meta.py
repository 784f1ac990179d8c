"""Alg. 1's build, at its edges: what the graph records about its build, exact refusals, the
settings passed on to K-means and to the action maps, the seed, and per-node means from a single
transition (checked against the graph's own edges, which test_graph_dtypes checks by hand)."""
from __future__ import annotations

import time

import numpy as np
import pytest

from ha_lab.eval.synthetic import GridWorld
from ha_msgs_py.errors import UsageError
from ha_planner import build as build_module
from ha_planner.build import build_graph_from_arrays, create_edge
from ha_planner.graph_meta import GraphConfig
from ha_planner.kmeans import KMeansConfig

W = GridWorld()


@pytest.fixture(scope="module")
def videos():
    return W.videos(40, 3, seed=4)


def _build(videos, **config):
    ent, actions, moved = videos
    return build_graph_from_arrays(ent, actions, GraphConfig(**({"num_clusters": 16} | config)),
                                   moved=moved, slot_is_object=True)


def test_the_graph_records_its_build(videos):
    config = GraphConfig(num_clusters=12, seed=3)
    ent, actions, moved = videos
    t0 = time.perf_counter()
    g = build_graph_from_arrays(ent, actions, config, moved=moved, slot_is_object=True)
    wall = time.perf_counter() - t0
    meta = g.meta
    assert meta.num_clusters == 12 and meta.num_nodes == g.num_nodes <= 12
    assert meta.config == config
    assert isinstance(meta.distinct_states, int) and 1 <= meta.distinct_states
    assert isinstance(meta.kmeans_inertia, float) and meta.kmeans_inertia >= 0.0
    assert isinstance(meta.kmeans_iterations, int) and meta.kmeans_iterations >= 0
    seconds = meta.build_seconds
    assert isinstance(seconds, float) and 0.0 <= seconds <= wall + 1e-3
    assert round(seconds, 3) == seconds  # milliseconds


def test_nothing_changed_is_refused_and_one_change_is_enough():
    ent, actions, moved = W.videos(2, 2, seed=0)
    still = ent[:, :1]
    two = type(ent)(*(np.concatenate([a, a], axis=1) for a in (still.z, still.s, still.attn)))
    with pytest.raises(UsageError) as err:
        build_graph_from_arrays(two, actions[:, :1], GraphConfig(num_clusters=2),
                                moved=np.zeros((2, 1), bool), slot_is_object=True)
    assert str(err.value) == "no transition in the buffer changed any entity (nothing to isolate)"
    one = build_graph_from_arrays(ent[:1, :2], actions[:1, :1], GraphConfig(num_clusters=2),
                                  moved=moved[:1, :1], slot_is_object=True)
    assert one.meta.transitions_used == 1 and one.num_edges == 1


def test_unbatched_entities_are_refused_with_a_usage_error(videos):
    ent, actions, _ = videos
    with pytest.raises(UsageError,
                       match=r"entities must be \[E, T, K, \.\.\.\] videos, got batch shape \(\)"):
        build_graph_from_arrays(ent[0, 0], actions, GraphConfig())


def test_graph_config_refusals_are_exact():
    with pytest.raises(UsageError) as err:
        GraphConfig(representation="z")
    assert str(err.value) == "representation must be 'attn' or 's', got 'z'"
    for bad in (0.0, -0.1, 1.5, 2.0):
        with pytest.raises(UsageError) as err:
            GraphConfig(precondition_support=bad)
        assert str(err.value) == "precondition_support must be in (0, 1]"
    assert GraphConfig(precondition_support=1.0).precondition_support == 1.0
    assert GraphConfig(precondition_support=1e-6).precondition_support == 1e-6


def test_k_means_gets_every_clustering_setting(videos, monkeypatch):
    seen = []
    real = build_module.kmeans
    monkeypatch.setattr(build_module, "kmeans",
                        lambda states, kc: seen.append(kc) or real(states, kc))
    _build(videos, num_clusters=9, max_iter=17, restarts=2, seed=5, max_fit_points=700,
           cluster_metric="sqeuclidean", bind_metric="cosine")
    (kc,) = seen
    assert kc == KMeansConfig(num_clusters=9, metric="sqeuclidean", max_iter=17, restarts=2,
                              seed=5, max_fit_points=700)


def test_the_seed_fixes_the_state_sample(videos):
    a, b, c = _build(videos, seed=1,
                     sample_size=50), _build(videos, seed=1, sample_size=50), _build(
videos, seed=2, sample_size=50)
    np.testing.assert_array_equal(a.sample_states, b.sample_states)
    assert not np.array_equal(a.sample_states, c.sample_states)


def test_the_ridge_setting_reaches_the_action_maps():
    """On noisy states (representation s) the maps have slopes, which a stiff ridge flattens."""
    ent, actions, moved = W.videos(40, 3, seed=4, noise=0.05)

    def maps(ridge):
        g = build_graph_from_arrays(ent, actions, GraphConfig(
            representation="s", num_clusters=16, map_ridge=ridge),
                                    moved=moved, slot_is_object=True)
        return g.node_pick_map[..., :-1], g.node_place_map[..., :-1]

    (pick_loose, place_loose), (pick_stiff, place_stiff) = maps(1e-3), maps(1e3)
    assert np.abs(pick_stiff).max() < 0.5 * np.abs(pick_loose).max()
    assert np.abs(place_stiff).max() < 0.5 * np.abs(place_loose).max()


def test_a_nodes_mean_points_from_a_single_transition():
    """Where one transition leaves (or enters) a node, its mean pick (place) point is that
    transition's: found from the edges, whose counts and mean actions say which it was."""
    g = _build(W.videos(3, 3, seed=4))
    out = np.bincount(g.edge_src, weights=g.edge_count, minlength=g.num_nodes)
    inc = np.bincount(g.edge_dst, weights=g.edge_count, minlength=g.num_nodes)
    singles_out = [m for m in range(g.num_nodes) if out[m] == 1]
    singles_in = [m for m in range(g.num_nodes) if inc[m] == 1]
    assert singles_out or singles_in, "the data has no one-transition node to check"
    for m in singles_out:
        e = int(np.flatnonzero(g.edge_src == m)[0])
        np.testing.assert_allclose(g.node_pick[m], g.edge_action_mean[e, :3], atol=1e-6)
    for m in singles_in:
        e = int(np.flatnonzero(g.edge_dst == m)[0])
        np.testing.assert_allclose(g.node_place[m], g.edge_action_mean[e, :3]
                                   + g.edge_action_mean[e, 3:], atol=1e-6)


def test_the_place_map_regresses_place_points_not_pick_minus_move(videos):
    """At a node's mean after-state the place map gives (about) the node's mean place point."""
    g = _build(videos)
    for m in np.flatnonzero(g.node_dst_count > 0):
        mean_state = g.centroids[m].astype(np.float64)
        a = g.node_place_map[m].astype(np.float64)
        point = a[:, :-1] @ mean_state + a[:, -1]
        np.testing.assert_allclose(point, g.node_place[m], atol=0.02)


def test_create_edge_keeps_int32_ends_and_float32_means():
    edges = create_edge(np.array([2, 0]), np.array([1, 1]), np.ones((2, 6)), 3)
    assert edges["edge_dst"].dtype == np.int32 and edges["edge_action_mean"].dtype == np.float32
