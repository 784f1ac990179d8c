"""The factorized transition graph (paper §2.1, Alg. 1) and the check that it suits an env.

Nodes are the centroids s_*^[m] of clustered entity states; an edge i -> j carries the action
a_t of a transition that took some entity from node i to node j (create-edge, overwritten in
buffer order as the paper does), plus statistics the paper does not need but analysis does.
Building lives in :mod:`ha_planner.build`; action selection in :mod:`ha_planner.control`.

Shapes:
    M  nodes            E  edges            D  state width (N tokens for attn, Ds for s)
    A  action width (6: w, Δw)              N  attention tokens           S  stored samples

Its versioned files (``graph.npz`` + ``graph.json``) are :mod:`ha_planner.graph_files`'.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np

from ha_msgs_py.errors import HAError

from .graph_meta import GraphMeta

__all__ = ["ARRAY_SCHEMA", "OPTIONAL_SCHEMA", "GraphError", "TransitionGraph", "check_for_env"]

#: the metadata ``statistics()`` shows
_SHOWN_META = ("representation", "isolate_metric", "cluster_metric", "bind_metric",
               "transitions_used", "isolate_accuracy", "distinct_states", "build_seconds")

#: array name -> (dtype, shape with symbolic dims); checked on construction and on load
ARRAY_SCHEMA = {
    "centroids": (np.float32, ("M", "D")),
    "edge_src": (np.int32, ("E",)),
    "edge_dst": (np.int32, ("E",)),
    "edge_action": (np.float32, ("E", "A")),
    "edge_action_mean": (np.float32, ("E", "A")),
    "edge_count": (np.int64, ("E",)),
    "node_count": (np.int64, ("M",)),
    "node_radius": (np.float32, ("M",)),
    "node_src_count": (np.int64, ("M",)),
    "node_dst_count": (np.int64, ("M",)),
    "node_pick": (np.float32, ("M", 3)),
    "node_place": (np.float32, ("M", 3)),
    "node_pick_map": (np.float32, ("M", 3, "D1")),
    "node_place_map": (np.float32, ("M", 3, "D1")),
    "precondition": (np.bool_, ("M", "M")),
    "node_mean_attn": (np.float16, ("M", "N")),
    "sample_states": (np.float16, ("S", "D")),
    "sample_labels": (np.int32, ("S",)),
}

#: arrays that graphs built before them lack (None there, and absent from their files)
OPTIONAL_SCHEMA = {
    "node_pick_bounds": (np.float32, ("M", 2, 3)),
    "node_place_bounds": (np.float32, ("M", 2, 3)),
}


class GraphError(HAError, ValueError):
    """A transition graph is inconsistent (shapes, indices, values or metadata)."""


@dataclass(frozen=True, eq=False)
class TransitionGraph:
    """Nodes, edges and preconditions of the per-entity transition graph (see module doc).

    ``precondition[j, j']`` is True when node j' was occupied by some context entity every time
    (or, with ``support`` < 1 at build, that often) an entity arrived at node j (Appx. B.3).
    ``node_pick[m]`` / ``node_place[m]`` are the mean pick point w of transitions leaving m and the
    mean place point w + Δw of transitions entering m (zero where the count is zero);
    ``node_pick_map`` / ``node_place_map`` [M, 3, D + 1] the affine state -> point maps of
    :mod:`ha_planner.action_model`, and ``node_pick_bounds`` / ``node_place_bounds`` [M, 2, 3]
    the low and high corners that hold the maps' points (the build's ``point_quantile`` of the
    points that left / entered each node; None in graphs built before them). ``meta`` is what
    the graph records of its build (:class:`ha_planner.graph_meta.GraphMeta`).
    """

    centroids: np.ndarray
    edge_src: np.ndarray
    edge_dst: np.ndarray
    edge_action: np.ndarray
    edge_action_mean: np.ndarray
    edge_count: np.ndarray
    node_count: np.ndarray
    node_radius: np.ndarray
    node_src_count: np.ndarray
    node_dst_count: np.ndarray
    node_pick: np.ndarray
    node_place: np.ndarray
    node_pick_map: np.ndarray
    node_place_map: np.ndarray
    precondition: np.ndarray
    node_mean_attn: np.ndarray
    sample_states: np.ndarray
    sample_labels: np.ndarray
    meta: GraphMeta
    node_pick_bounds: np.ndarray | None = None
    node_place_bounds: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name, (dtype, _) in (ARRAY_SCHEMA | OPTIONAL_SCHEMA).items():
            if getattr(self, name) is None and name in ARRAY_SCHEMA:
                raise GraphError(f"{name} is missing")
            if getattr(self, name) is not None:
                object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=dtype))
        self._validate()

    # ---- derived -------------------------------------------------------------------------
    @property
    def num_nodes(self) -> int:
        return int(self.centroids.shape[0])

    @property
    def num_edges(self) -> int:
        return int(self.edge_src.shape[0])

    @property
    def representation(self) -> str:
        """``"attn"`` or ``"s"``: which entity field the nodes cluster (Table 6)."""
        return self.meta.representation

    @cached_property
    def edge_index(self) -> np.ndarray:
        """[M, M] int32: the edge id of i -> j, or -1 where none was observed."""
        index = np.full((self.num_nodes, self.num_nodes), -1, dtype=np.int32)
        index[self.edge_src, self.edge_dst] = np.arange(self.num_edges, dtype=np.int32)
        return index

    def has_edge(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Whether i -> j was observed: i, j [...] int -> [...] bool."""
        return self.edge_index[np.asarray(i), np.asarray(j)] >= 0

    def statistics(self) -> dict:
        """Sizes and spreads for ``ha graph show``: nodes, edges, preconditions, transitions per
        edge."""
        def spread(a: np.ndarray) -> dict:
            a = np.asarray(a, np.float64)
            if a.size == 0:
                return {}
            return {"min": float(a.min()), "median": float(np.median(a)),
                    "mean": round(float(a.mean()), 3), "max": float(a.max())}

        pre = self.precondition.sum(1)
        off = self.edge_src != self.edge_dst
        return {
            "nodes": self.num_nodes, "edges": self.num_edges, "self_loops": int((~off).sum()),
            "edge_density": round(float(off.sum()) / max(self.num_nodes * (self.num_nodes - 1), 1),
                                  4),
            "transitions_per_edge": spread(self.edge_count),
            "precondition_sizes": {int(k): int(v)
                                   for k, v in zip(*np.unique(pre, return_counts=True))},
            "states_per_node": spread(self.node_count), "node_radius": spread(self.node_radius),
            "sources": int((self.node_src_count > 0).sum()),
            "destinations": int((self.node_dst_count > 0).sum()),
            **{k: getattr(self.meta, k) for k in _SHOWN_META if k not in self.meta.unset},
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """Every array the graph holds (the optional ones where present)."""
        return {name: getattr(self, name) for name in ARRAY_SCHEMA | OPTIONAL_SCHEMA
                if getattr(self, name) is not None}

    # ---- checks --------------------------------------------------------------------------
    def _validate(self) -> None:
        dims: dict[str, int] = {}
        for name, (_, shape) in (ARRAY_SCHEMA | OPTIONAL_SCHEMA).items():
            arr = getattr(self, name)
            if arr is None:
                continue
            if arr.ndim != len(shape):
                raise GraphError(f"{name} must have {len(shape)} dims {shape}, got shape "
                                 f"{arr.shape}")
            for sym, size in zip(shape, arr.shape):
                want = dims.setdefault(sym, size) if isinstance(sym, str) else sym
                if size != want:
                    raise GraphError(f"{name} has shape {arr.shape}; dimension {sym} should be "
                                     f"{want}")
            if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
                raise GraphError(f"{name} holds non-finite values")
        m = dims["M"]
        if dims["D1"] != dims["D"] + 1:
            raise GraphError(f"action maps have {dims['D1']} columns; the state width is "
                             f"{dims['D']}")
        if m < 1:
            raise GraphError("a graph needs at least one node")
        for name in OPTIONAL_SCHEMA:
            b = getattr(self, name)
            if b is not None and np.any(b[:, 0] > b[:, 1]):
                raise GraphError(f"{name} has a low corner above its high corner")
        for name in ("edge_src", "edge_dst", "sample_labels"):
            arr = getattr(self, name)
            if arr.size and (arr.min() < 0 or arr.max() >= m):
                raise GraphError(f"{name} indexes nodes outside [0, {m})")
        if len(np.unique(self.edge_src.astype(np.int64) * m + self.edge_dst)) != self.num_edges:
            raise GraphError("duplicate edges (create-edge keeps one action per node pair)")
        if not isinstance(self.meta, GraphMeta):
            raise GraphError(f"meta must be a GraphMeta, got {type(self.meta).__name__}")


def check_for_env(graph: TransitionGraph, env: str, workspace_low=None, workspace_high=None,
                  source: str = "the graph") -> None:
    """Refuse a graph built for another env, or whose edge actions leave the env's workspace.

    The workspace defaults to the one the graph's dataset recorded. A pick or place point may lie
    off the workspace by less than the workspace's own size (a place point snaps back to it), not
    more: such actions can only miss, and an evaluation would quietly score zero.
    """
    built = graph.meta.env
    if built is not None and built != env:
        raise GraphError(f"{source} was built for {built}, not {env}")
    if workspace_low is None or workspace_high is None:
        data = graph.meta.data_meta or {}
        workspace_low, workspace_high = data.get("workspace_low"), data.get("workspace_high")
    if workspace_low is None or workspace_high is None or graph.num_edges == 0:
        return
    low, high = np.asarray(workspace_low, np.float64), np.asarray(workspace_high, np.float64)
    span = high - low
    pick = graph.edge_action[:, :3].astype(np.float64)
    for name, points in (("pick", pick), ("place", pick + graph.edge_action[:, 3:])):
        off = np.any((points < low - span) | (points > high + span), axis=1)
        if off.any():
            i = int(np.argmax(off))
            raise GraphError(f"{source}: the {name} point {np.round(points[i], 3).tolist()} of "
                             f"edge {i} lies "
                             f"off the {env} workspace {low.tolist()}..{high.tolist()} by more "
                             f"than its size")


# keep the dataclass field list and the schema in step (a new field needs a schema entry)
assert {f.name for f in fields(TransitionGraph)} == set(ARRAY_SCHEMA) | set(OPTIONAL_SCHEMA) | {
    "meta"}
