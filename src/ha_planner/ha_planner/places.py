"""Nodes of one place (beyond the paper), merged for select-constraint.

K-means over learned states can give one place two nodes (the block-stack dSLATE graph: 18 nodes
for 16 places). Alg. 2 then moves a cube bound to one of them whose goal binds to the other, and
a cube on one leaves the other "free" and a precondition on it unmet. A node's mean place point
(pick point where nothing arrived) tells which nodes are one place: :func:`place_representatives`
joins nodes within ``tolerance`` of each other and names each group by its most visited node;
:func:`merge_places` makes the representatives the only nodes entities move between. HAPolicy
binds to the nearest node, then to its representative (``ControlConfig.same_place``).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from .graph import TransitionGraph

__all__ = ["node_points", "place_representatives", "merge_places"]


def node_points(graph: TransitionGraph) -> np.ndarray:
    """[M, 3]: each node's mean place point, or its mean pick point where nothing arrived."""
    return np.where((graph.node_dst_count > 0)[:, None], graph.node_place, graph.node_pick)


def place_representatives(graph: TransitionGraph, tolerance: float) -> np.ndarray:
    """[M] int: the most visited node of each node's place (nodes whose points lie within
    ``tolerance`` m of each other, transitively); a node alone in its place is its own."""
    pts = node_points(graph).astype(np.float64)
    near = np.linalg.norm(pts[:, None] - pts[None], axis=-1) <= tolerance
    _, group = connected_components(csr_matrix(near), directed=False)
    rep = np.arange(graph.num_nodes)
    for g in np.unique(group):
        members = np.flatnonzero(group == g)
        rep[members] = members[np.argmax(graph.node_count[members])]
    return rep


def merge_places(graph: TransitionGraph, rep: np.ndarray) -> TransitionGraph:
    """The graph over places: only representatives are nodes that entities move between.

    * preconditions: row j is its representative's, and it needs a representative wherever that
      row needs any node of the representative's place;
    * counts: a place's visits, departures and arrivals are its representative's;
    * edges: each runs between the representatives of its ends; of the edges that then join the
      same two places, the most observed one stays, with their summed count.

    Centroids, radii and the point maps stay per node (binding and regressed points use them).
    """
    rep = np.asarray(rep, np.int64)
    m = graph.num_nodes
    onto = np.zeros((m, m), np.int64)
    onto[np.arange(m), rep] = 1  # node -> its representative
    needs = (graph.precondition[rep].astype(np.int64) @ onto) > 0
    needs &= rep[None, :] != rep[:, None]  # a place never needs itself
    needs[rep != np.arange(m)] = False  # rows of the other members are never read

    def onto_reps(count):
        return np.bincount(rep, weights=count, minlength=m).astype(np.int64)

    src, dst = rep[graph.edge_src], rep[graph.edge_dst]
    pair = src * m + dst
    order = np.lexsort((-graph.edge_count, pair))  # by pair, most observed first
    first = order[np.r_[True, pair[order][1:] != pair[order][:-1]]]
    total = np.bincount(np.unique(pair, return_inverse=True)[1], weights=graph.edge_count)
    keep = np.sort(first)
    summed = total[np.searchsorted(np.unique(pair), pair[keep])].astype(np.int64)
    return replace(graph, precondition=needs, node_count=onto_reps(graph.node_count),
                   node_src_count=onto_reps(graph.node_src_count),
                   node_dst_count=onto_reps(graph.node_dst_count),
                   edge_src=src[keep], edge_dst=dst[keep], edge_action=graph.edge_action[keep],
                   edge_action_mean=graph.edge_action_mean[keep], edge_count=summed)
