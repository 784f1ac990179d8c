"""A scene bound to the graph, and the possibility tests of select-constraint (Appx. B.3).

After align, every current entity h_t^k and goal constraint h_g^k is bound to a node
(i[k], j[k]). The tests here decide which transitions i[k] -> j[k] are *possible*:

* edge exists: the graph saw i -> j (or, with factored edges, saw i as a source and j as a
  destination);
* precondition (paper): every node in precondition[j] is held by some *context* entity;
* support (beyond the paper, from the same learned preconditions): if node n needs node i
  (precondition[n, i]) and another entity holds n, the entity at i carries it and cannot move;
* free destination (beyond the paper): no other entity holds j;
* settled support (beyond the paper): the entities holding j's preconditions are settled
  (at their goal node, or unconstrained); resting on one that must still move means moving
  the placed entity again.

Shapes: K slots, M nodes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .graph import TransitionGraph

__all__ = ["BoundScene", "edge_exists", "precondition_ok", "supporting", "free_destination",
           "settled_support"]


@dataclass(frozen=True)
class BoundScene:
    """Aligned current entities and goal constraints bound to nodes.

    i, j [K]: nodes of h_t^k and h_g^k; on [K]: the current entity holds node i[k] (present and
    within reach); goal_on [K]: slot k carries a constraint; held [K, M]: entity k holds node m.
    """

    i: np.ndarray
    j: np.ndarray
    on: np.ndarray
    goal_on: np.ndarray
    held: np.ndarray

    @classmethod
    def make(cls, i: np.ndarray, j: np.ndarray, on: np.ndarray, goal_on: np.ndarray,
             num_nodes: int) -> "BoundScene":
        held = np.zeros((len(i), num_nodes), dtype=bool)
        held[np.flatnonzero(on), i[on]] = True
        return cls(i, j, on, goal_on, held)

    @property
    def others(self) -> np.ndarray:
        """[K, M]: nodes held by entities other than k (the context of entity k)."""
        count = self.held.sum(0, dtype=np.int64)[None, :] - self.held
        return count > 0

    @property
    def todo(self) -> np.ndarray:
        """[K]: constraints not yet satisfied (i != j) on present entities."""
        return self.goal_on & self.on & (self.i != self.j)

    @property
    def settled(self) -> np.ndarray:
        """[K]: entities that need not move: at their goal node, or unconstrained."""
        return self.on & (~self.goal_on | (self.i == self.j))


def edge_exists(graph: TransitionGraph, i: np.ndarray, j: np.ndarray,
                factored: bool) -> np.ndarray:
    """[...] bool: a transition i -> j is in the graph (factored: any seen source to any seen
    destination)."""
    if factored:
        return (graph.node_src_count[i] > 0) & (graph.node_dst_count[j] > 0) & (i != j)
    return graph.has_edge(i, j)


def precondition_ok(graph: TransitionGraph, dest: np.ndarray, context: np.ndarray) -> np.ndarray:
    """Appx. B.3: dest [K], context [K, M] (nodes held by the other entities) -> [K] bool."""
    need = graph.precondition[dest]  # [K, M]
    return ~(need & ~context).any(1)


def supporting(graph: TransitionGraph, scene: BoundScene) -> np.ndarray:
    """[K]: entity k's node is a precondition of a node another entity holds (it carries it)."""
    depends = graph.precondition[:, scene.i].T  # [K, M]: node m needs node i[k]
    return scene.on & (depends & scene.others).any(1)


def free_destination(scene: BoundScene, dest: np.ndarray) -> np.ndarray:
    """[K]: no other entity holds dest[k]."""
    return ~scene.others[np.arange(len(dest)), dest]


def settled_support(graph: TransitionGraph, scene: BoundScene, dest: np.ndarray) -> np.ndarray:
    """[K]: every precondition node of dest[k] is held by a settled entity other than k."""
    settled_held = scene.held & scene.settled[:, None]  # [K, M]
    count = settled_held.sum(0, dtype=np.int64)[None, :] - settled_held
    return ~(graph.precondition[dest] & ~(count > 0)).any(1)
