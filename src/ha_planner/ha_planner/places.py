"""Nodes that stand for one place (beyond the paper): merged for select-constraint.

K-means over learned states can give one place two nodes: on block-stack the shipped dSLATE
graph has 18 nodes for 16 places, two (column, level) places split in two by how their masks
look. Alg. 2 then takes a cube bound to one node, whose goal binds to the other, for an
unsatisfied constraint (i != j) and moves it onto its own place, and a cube holding one
duplicate leaves the other "free" and a precondition on it unmet.

The graph's own actions tell which nodes are one place, with no ground truth: a node's mean
place point (its mean pick point where nothing arrived at it). :func:`place_representatives`
joins nodes whose points lie within ``tolerance`` of each other (connected components) and
names each group by its most visited node; :func:`merge_places` gives every group its
representative's precondition row, with the needed nodes widened to their groups.
:class:`ha_planner.control.HAPolicy` binds to the nearest node as before, then to that node's
representative (``ControlConfig.same_place``).

Shapes: M nodes.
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
    """The graph with preconditions over places: row j is its representative's, and it needs a
    representative wherever that row needs any node of the representative's place."""
    rep = np.asarray(rep, np.int64)
    m = graph.num_nodes
    onto = np.zeros((m, m), bool)
    onto[np.arange(m), rep] = True  # node -> its representative
    needs = (graph.precondition[rep].astype(np.int64) @ onto.astype(np.int64)) > 0
    np.fill_diagonal(needs, False)
    needs &= rep[None, :] != rep[:, None]  # a place never needs itself
    return replace(graph, precondition=needs)
