"""What HA does when select-constraint finds no possible transition (Appx. B.3, last paragraph).

The paper samples a random action and names a better method as future work. Two options
beyond the paper, both using only the graph:

* :class:`ShortestPaths`: the first hop of a fewest-hop path i -> ... -> j over observed edges
  (scipy.sparse.csgraph Dijkstra), so a missing direct edge becomes a multi-hop plan.
* make room (:func:`room_options`, then :func:`choose_move` draws one): move an obstacle out of
  the way. Obstacles of an unsatisfied constraint k are the entities its entity carries
  (support) and the entity holding its destination; one that can move goes to a free,
  reachable node whose preconditions hold, preferring nodes that no pending constraint needs
  (neither a destination nor a destination's precondition). With no obstacle to move, an
  entity fills a missing precondition node of a pending constraint (in the partial setting the
  goal does not show the supports it needs).

Shapes: K slots, M nodes.
"""
from __future__ import annotations

import numpy as np

from .graph import TransitionGraph
from .scene import BoundScene, edge_exists, precondition_ok, supporting

__all__ = ["ShortestPaths", "choose_move", "room_options"]


class ShortestPaths:
    """Fewest-hop paths over a graph's observed edges (self-loops dropped), cached per source."""

    def __init__(self, graph: TransitionGraph) -> None:
        from scipy.sparse import csr_matrix

        off = graph.edge_src != graph.edge_dst
        self.adjacency = csr_matrix((np.ones(off.sum()),
                                     (graph.edge_src[off], graph.edge_dst[off])),
                                    shape=(graph.num_nodes, graph.num_nodes))
        self._pred: dict[int, np.ndarray] = {}

    def path(self, i: int, j: int) -> tuple[int, ...]:
        """Nodes (i, ..., j) of a fewest-hop path, or () if j is unreachable or j == i."""
        if i not in self._pred:
            from scipy.sparse.csgraph import dijkstra

            _, pred = dijkstra(self.adjacency, directed=True, indices=i, unweighted=True,
                               return_predecessors=True)
            self._pred[i] = pred
        pred = self._pred[i]
        if j == i or pred[j] < 0:
            return ()
        nodes = [j]
        while nodes[-1] != i:
            nodes.append(int(pred[nodes[-1]]))
        return tuple(reversed(nodes))

    def first_hops(self, scene: BoundScene, valid: np.ndarray) -> np.ndarray:
        """[K]: the node after i[k] on a path to j[k] for valid k, else -1."""
        hop = np.full(len(scene.i), -1, dtype=np.int64)
        for k in np.flatnonzero(valid):
            p = self.path(int(scene.i[k]), int(scene.j[k]))
            if len(p) >= 2:
                hop[k] = p[1]
        return hop


def _obstacles(graph: TransitionGraph, scene: BoundScene) -> np.ndarray:
    """[K] bool: entities standing in the way of some unsatisfied constraint k: those k carries,
    the one holding k's destination, k itself where it stands on a support its own goal needs,
    and, transitively, whatever rests on an obstacle."""
    pre = graph.precondition
    blocks = np.zeros(len(scene.i), dtype=bool)
    for k in np.flatnonzero(scene.todo):
        # nodes that need k's node: k carries them
        blocks |= scene.held[:, pre[:, scene.i[k]]].any(1)
        blocks |= scene.held[:, scene.j[k]]  # whoever holds k's destination
        # k must leave before its support can be laid
        blocks[k] |= bool(pre[scene.j[k], scene.i[k]])
    for _ in range(len(blocks)):  # what rests on an obstacle must move first
        above = pre[:, scene.held[blocks].any(0)].any(1)
        grown = blocks | scene.held[:, above].any(1)
        if np.array_equal(grown, blocks):
            break
        blocks = grown
    return blocks & scene.on


def _reachable(graph: TransitionGraph, scene: BoundScene, b: int, factored: bool,
               use_preconditions: bool) -> np.ndarray:
    """[M]: free nodes entity b can be moved to now (edge exists, preconditions hold)."""
    dest = np.arange(graph.num_nodes)
    ok = edge_exists(graph, np.full(len(dest), scene.i[b]), dest, factored)
    ok &= ~scene.others[b] & (dest != scene.i[b])
    if use_preconditions:
        ok &= precondition_ok(graph, dest, np.repeat(scene.others[b][None], len(dest), 0))
    return ok


def _needed(graph: TransitionGraph, scene: BoundScene) -> np.ndarray:
    """[M]: destinations of pending constraints and their preconditions."""
    pending = np.flatnonzero(scene.todo)
    needed = np.zeros(graph.num_nodes, dtype=bool)
    needed[scene.j[pending]] = True
    needed |= graph.precondition[scene.j[pending]].any(0)
    return needed


def _clear_options(graph, scene, factored, use_preconditions) -> list[tuple[int, np.ndarray]]:
    """Obstacles (carried by, or sitting on the destination of, a pending constraint) and the
    free nodes each can go to, preferring nodes no pending constraint needs."""
    movable = _obstacles(graph, scene) & ~supporting(graph, scene)
    needed = _needed(graph, scene)
    options = []
    for b in np.flatnonzero(movable):
        ok = _reachable(graph, scene, b, factored, use_preconditions)
        if ok.any():
            options.append((b, np.flatnonzero(ok & ~needed) if (ok & ~needed).any()
                            else np.flatnonzero(ok)))
    return options


def _support_options(graph, scene, factored, use_preconditions) -> list[tuple[int, np.ndarray]]:
    """Entities free to fill a missing precondition node of a pending constraint, and those
    nodes: unconstrained entities first (the partial setting's supports), then unsatisfied ones."""
    missing = np.zeros(graph.num_nodes, dtype=bool)
    for k in np.flatnonzero(scene.todo):
        missing |= graph.precondition[scene.j[k]] & ~scene.others[k]
    if not missing.any():
        return []
    free = scene.on & ~supporting(graph, scene)
    for group in (free & ~scene.goal_on, free & scene.todo):
        options = []
        for b in np.flatnonzero(group):
            ok = _reachable(graph, scene, b, factored, use_preconditions) & missing
            if ok.any():
                options.append((b, np.flatnonzero(ok)))
        if options:
            return options
    return []


def room_options(graph: TransitionGraph, scene: BoundScene, factored: bool,
                 use_preconditions: bool) -> list[tuple[int, np.ndarray]]:
    """The (entity, destination nodes [n]) pairs make-room chooses among: moves that clear
    the way for a pending constraint or else (with preconditions) build its support; [] if none."""
    return (_clear_options(graph, scene, factored, use_preconditions)
            or (_support_options(graph, scene, factored, use_preconditions) if use_preconditions
                else []))


def choose_move(options: list[tuple[int, np.ndarray]],
                rng: np.random.Generator) -> tuple[int, int] | None:
    """One (entity, node) of ``options`` (:func:`room_options`), uniformly at each level: an
    entity, then one of its nodes; None if there are none."""
    if not options:
        return None
    b, dests = options[int(rng.integers(len(options)))]
    return int(b), int(dests[int(rng.integers(len(dests)))])

