"""Nodes of one place (places.py): grouped by their mean points, merged for select-constraint,
and read by the policy with ``same_place``; a grid graph with one cell given two nodes."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ha_lab.eval.synthetic import GridWorld
from ha_planner.control import ControlConfig, HAPolicy
from ha_planner.places import merge_places, node_points, place_representatives

from stack_helpers import synthetic_grid_graph

W = GridWorld()
CELL, NEEDY = 5, 9  # the cell given a second node; a cell whose node is made to need it


@pytest.fixture(scope="module")
def base():
    return synthetic_grid_graph()


def _node_of_cell(graph, cell):
    return int(np.argmax(graph.centroids[:16] @ W.masks[cell]))


def _with_duplicate(graph):
    """Node M: a second node of CELL (its mask plus a faint wash: it binds what looks like that),
    with one copy of each of the cell node's edges, one visit, and NEEDY needing it."""
    m, new = _node_of_cell(graph, CELL), graph.num_nodes
    centroid = graph.centroids[m] + 0.3 * graph.centroids[m].max()

    def add(name, row):
        return np.concatenate([getattr(graph, name), row[None]])

    into, out = graph.edge_dst == m, graph.edge_src == m
    pre = np.zeros((new + 1, new + 1), bool)
    pre[:new, :new] = graph.precondition
    pre[_node_of_cell(graph, NEEDY), new] = True
    ones = np.ones(int(into.sum() + out.sum()), np.int64)
    return dataclasses.replace(
        graph, centroids=add("centroids", centroid), node_count=add("node_count", np.array(1)),
        node_radius=add("node_radius", graph.node_radius[m]),
        node_src_count=add("node_src_count", np.array(1)),
        node_dst_count=add("node_dst_count", np.array(1)),
        node_pick=add("node_pick", graph.node_pick[m]),
        node_place=add("node_place", graph.node_place[m]),
        node_pick_map=add("node_pick_map", graph.node_pick_map[m]),
        node_place_map=add("node_place_map", graph.node_place_map[m]),
        node_pick_bounds=add("node_pick_bounds", graph.node_pick_bounds[m]),
        node_place_bounds=add("node_place_bounds", graph.node_place_bounds[m]),
        node_mean_attn=add("node_mean_attn", graph.node_mean_attn[m]),
        precondition=pre,
        edge_src=np.r_[graph.edge_src, graph.edge_src[into], np.full(out.sum(), new)],
        edge_dst=np.r_[graph.edge_dst, np.full(into.sum(), new), graph.edge_dst[out]],
        edge_action=np.r_[graph.edge_action, graph.edge_action[into] + 0.01,
                          graph.edge_action[out] + 0.01],
        edge_action_mean=np.r_[graph.edge_action_mean, graph.edge_action_mean[into],
                               graph.edge_action_mean[out]],
        edge_count=np.r_[graph.edge_count, ones])


def test_nodes_of_one_place_share_the_most_visited_representative(base):
    g = _with_duplicate(base)
    m, new = _node_of_cell(base, CELL), base.num_nodes
    np.testing.assert_allclose(node_points(g)[new], node_points(g)[m])
    rep = place_representatives(g, 0.02)
    assert rep[new] == m and rep[m] == m
    others = np.setdiff1d(np.arange(g.num_nodes), [new])
    assert (rep[others] == others).all()  # the grid's cells lie 0.1 m apart
    assert (place_representatives(base, 0.02) == np.arange(base.num_nodes)).all()


def test_merging_moves_edges_counts_and_preconditions_onto_the_representative(base):
    g = _with_duplicate(base)
    m, new, needy = _node_of_cell(base, CELL), base.num_nodes, _node_of_cell(base, NEEDY)
    h = merge_places(g, place_representatives(g, 0.02))
    assert not ((h.edge_src == new) | (h.edge_dst == new)).any()
    assert h.num_edges == base.num_edges and h.edge_count.sum() == g.edge_count.sum()
    e = h.edge_index[h.edge_src[h.edge_dst == m][0], m]
    assert h.edge_count[e] == base.edge_count[base.edge_index[h.edge_src[e], m]] + 1
    np.testing.assert_array_equal(h.edge_action[e], base.edge_action[base.edge_index[
        h.edge_src[e], m]])  # the most observed edge's action stays
    assert h.node_count[m] == base.node_count[m] + 1 and h.node_count[new] == 0
    assert h.node_dst_count[new] == 0 and h.node_src_count[new] == 0
    assert h.node_dst_count[m] == base.node_dst_count[m] + 1
    assert h.node_src_count[m] == base.node_src_count[m] + 1
    assert h.precondition[needy, m] and not h.precondition[:, new].any()


def test_the_place_point_and_its_boundary_and_the_most_visited_member(base):
    """A node nothing arrived at stands at its pick point; points exactly ``tolerance`` apart
    are one place; the representative is the most visited member, not the first."""
    g = _with_duplicate(base)
    m, new = _node_of_cell(base, CELL), base.num_nodes
    lonely = dataclasses.replace(g, node_dst_count=np.where(np.arange(g.num_nodes) == new, 0,
                                                            g.node_dst_count),
                                 node_pick=g.node_pick + 0.003, node_place=g.node_place)
    np.testing.assert_allclose(node_points(lonely)[new], g.node_pick[new] + 0.003)
    np.testing.assert_allclose(node_points(lonely)[m], g.node_place[m])
    gap = float(np.linalg.norm(node_points(lonely)[new] - node_points(lonely)[m]))
    assert place_representatives(lonely, gap)[new] == m
    assert place_representatives(lonely, gap * 0.999)[new] == new
    busy = dataclasses.replace(g, node_count=np.where(np.arange(g.num_nodes) == new,
                                                      10 ** 6, g.node_count))
    rep = place_representatives(busy, 0.02)
    assert rep[m] == new and rep[new] == new


def test_same_place_sees_a_goal_on_the_other_node_as_satisfied(base):
    """Entity 0 binds to the duplicate, its goal to the cell's own node: one place, nothing to
    do, so the policy moves entity 1 instead; without same_place entity 0 is a candidate too."""
    g = _with_duplicate(base)
    colors = np.eye(3)[:2]
    current = W.entities(np.array([CELL, 0]), colors, 3)
    attn = current.attn.copy()
    attn[0] = g.centroids[-1]  # looks like the duplicate node
    attn[2] = np.clip(1.0 - attn[:2].sum(0), 0.0, None)
    current = dataclasses.replace(current, attn=attn)
    goal = W.entities(np.array([CELL, 3]), colors, 3)
    cfg = {"use_preconditions": False, "edge_action": "factored"}
    merged = HAPolicy(g, ControlConfig(**cfg, same_place=0.02), seed=0)
    plain = HAPolicy(g, ControlConfig(**cfg), seed=0)
    assert merged.act(current, goal)[1].candidates.tolist() == [False, True, False]
    assert plain.act(current, goal)[1].candidates.tolist() == [True, True, False]
    off = HAPolicy(g, ControlConfig(**cfg, same_place=0.0), seed=0)  # --option same_place=0
    assert off.act(current, goal)[1].candidates.tolist() == [True, True, False]


def test_a_precondition_on_the_duplicate_is_met_by_an_entity_on_the_cell(base):
    """NEEDY needs the duplicate node; an entity bound to the cell's own node meets it only when
    the two are one place."""
    g = _with_duplicate(base)
    colors = np.eye(3)[:2]
    current = W.entities(np.array([CELL, 0]), colors, 3)
    goal = W.entities(np.array([CELL, NEEDY]), colors, 3)
    cfg = {"use_preconditions": True, "edge_action": "factored"}
    merged = HAPolicy(g, ControlConfig(**cfg, same_place=0.02), seed=0)
    plain = HAPolicy(g, ControlConfig(**cfg), lambda: np.zeros(6, np.float32), seed=0)
    assert merged.act(current, goal)[1].candidates.tolist() == [False, True, False]
    assert plain.act(current, goal)[1].candidates.tolist() == [False, False, False]


def test_same_place_must_be_a_distance():
    from ha_msgs_py.errors import UsageError

    with pytest.raises(UsageError, match="same_place must be a distance"):
        ControlConfig(same_place=-1.0)
