"""MGS's monolithic graph: one node per entity-*set* state, edges tagged with actions, Dijkstra.

The node keys, the edge rule and the planning step of MGS (paper App. C; the method itself, which
binds slots to HA's clusters, is :mod:`.mgs`). A key is the sorted tuple of a set's per-slot
cluster ids (absent slots -1), so it does not depend on slot order; an edge keeps the action of
the last transition between its two nodes; every edge costs 1.

Shapes:
    E videos, T frames, K slots, A = 6 action width, V nodes, M edges
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ha_msgs_py.errors import UsageError
from ha_msgs_py.files import atomic_write, make_dir, write_json

__all__ = ["FORMAT", "MonolithicGraph", "PlanResult", "build_monolithic_graph", "set_keys"]

FORMAT = "ha-mgs-graph/1"


def set_keys(node_ids: np.ndarray, present: np.ndarray | None = None) -> np.ndarray:
    """Per-slot cluster ids [..., K] (and present [..., K] bool) -> monolithic keys [..., K].

    Absent slots become -1; the ids are sorted along K, so the -1 padding comes first.
    """
    ids = np.asarray(node_ids)
    if ids.ndim < 1 or not np.issubdtype(ids.dtype, np.integer):
        raise UsageError(f"node ids must be an integer array [..., K], got {ids.dtype} "
                         f"{ids.shape}")
    if present is not None:
        if np.shape(present) != ids.shape:
            raise UsageError(f"present {np.shape(present)} must match node ids {ids.shape}")
        ids = np.where(present, ids, -1)
    return np.sort(ids.astype(np.int64), axis=-1)


def _compact(key: np.ndarray) -> bytes:
    """A key without its -1 padding, sorted, as bytes: keys of any slot count compare by
    content."""
    key = np.asarray(key, np.int64)
    return np.sort(key[key >= 0]).tobytes()


@dataclass(frozen=True)
class PlanResult:
    """One planning step. ``action`` is None when MGS must fall back to a random action."""

    action: np.ndarray | None  #: [A] float32 or None
    status: str  #: "planned" | "unbound_current" | "unbound_goal" | "at_goal" | "no_path"
    path_length: int = 0  #: edges on the path (0 unless planned)

    @property
    def source(self) -> str:
        """Where the action comes from, in the harness's terms: ``"path"`` or ``"random"``."""
        return "path" if self.action is not None else "random"


class MonolithicGraph:
    """Nodes are entity-set keys [V, K]; edges (src [M], dst [M]) carry actions [M, A]."""

    def __init__(self, keys: np.ndarray, src: np.ndarray, dst: np.ndarray,
                 actions: np.ndarray) -> None:
        from scipy.sparse import csr_matrix

        self.keys = np.ascontiguousarray(keys, dtype=np.int64)
        self.src, self.dst = np.asarray(src, np.int64), np.asarray(dst, np.int64)
        self.actions = np.asarray(actions, np.float32)
        v = len(self.keys)
        if not (len(self.src) == len(self.dst) == len(self.actions)):
            raise UsageError("src, dst and actions must list the same edges")
        if len(self.src) and (self.src.min() < 0 or max(self.src.max(), self.dst.max()) >= v):
            raise UsageError("edge endpoints must index the nodes")
        pairs = self.src * max(v, 1) + self.dst
        if len(np.unique(pairs)) != len(pairs) or np.any(self.src == self.dst):
            raise UsageError("edges must be unique and never self-loops")
        self._index = {_compact(k): i for i, k in enumerate(self.keys)}
        if len(self._index) != v:
            raise UsageError("node keys must be distinct")
        self._edge = {(int(s), int(d)): i for i, (s, d) in enumerate(zip(self.src, self.dst))}
        # unit weights > 0: csr stores explicit entries, and 0 would read as "no edge"
        self.matrix = csr_matrix((np.ones(len(self.src)), (self.src, self.dst)), shape=(v, v))

    @property
    def num_nodes(self) -> int:
        return len(self.keys)

    @property
    def num_edges(self) -> int:
        return len(self.src)

    def node(self, key: np.ndarray) -> int | None:
        """The node of a monolithic key [K] (:func:`set_keys`), or None if the set does not
        bind."""
        return self._index.get(_compact(key))

    def plan(self, current_key: np.ndarray, goal_key: np.ndarray) -> PlanResult:
        """Dijkstra from the current node to the goal node; the first edge's action."""
        from scipy.sparse.csgraph import dijkstra

        i, j = self.node(current_key), self.node(goal_key)
        if i is None:
            return PlanResult(None, "unbound_current")
        if j is None:
            return PlanResult(None, "unbound_goal")
        if i == j:
            return PlanResult(None, "at_goal")
        dist, pred = dijkstra(self.matrix, directed=True, indices=i, return_predecessors=True)
        if not np.isfinite(dist[j]):
            return PlanResult(None, "no_path")
        step, length = j, 0
        while pred[step] != i:  # walk back to the node right after the source
            step = int(pred[step])
            length += 1
        return PlanResult(self.actions[self._edge[(i, step)]].copy(), "planned", length + 1)

    # ---- persistence (npz without pickle + json) -------------------------------------------
    def save(self, directory: str | os.PathLike, meta: dict | None = None) -> Path:
        out = make_dir(directory)
        arrays = {"keys": self.keys, "src": self.src, "dst": self.dst, "actions": self.actions}
        atomic_write(out / "mgs.npz", lambda tmp: _savez(tmp, arrays))  # a full disk names it
        info = {"format": FORMAT, "nodes": self.num_nodes, "edges": self.num_edges, **(meta or {})}
        write_json(out / "mgs.json", info)
        return out

    @classmethod
    def load(cls, directory: str | os.PathLike) -> MonolithicGraph:
        path = Path(directory)
        try:
            info = json.loads((path / "mgs.json").read_text())
            with np.load(path / "mgs.npz", allow_pickle=False) as f:
                arrays = {k: f[k] for k in ("keys", "src", "dst", "actions")}
        except (OSError, KeyError, ValueError) as exc:
            raise OSError(f"{path} is not an MGS graph: {exc}") from None
        if info.get("format") != FORMAT:
            raise UsageError(f"{path}/mgs.json has format {info.get('format')!r}, expected "
                             f"{FORMAT!r}")
        return cls(arrays["keys"], arrays["src"], arrays["dst"], arrays["actions"])


def build_monolithic_graph(node_ids: np.ndarray, actions: np.ndarray,
                           present: np.ndarray | None = None) -> MonolithicGraph:
    """The MGS graph from dataset videos whose slots are bound to HA's clusters.

    Args:
        node_ids: [E, T, K] int, the per-entity cluster id of every slot of every frame.
        actions: [E, T-1, A] the action of each transition.
        present: [E, T, K] bool, which slots hold something (None: all).
    """
    ids = np.asarray(node_ids)
    actions = np.asarray(actions)
    if ids.ndim != 3 or actions.shape[:2] != (ids.shape[0], ids.shape[1] - 1):
        raise UsageError(f"need node_ids [E, T, K] and actions [E, T-1, A], got {ids.shape} and "
                         f"{actions.shape}")
    e, t, k = ids.shape
    keys, inverse = np.unique(set_keys(ids, present).reshape(e * t, k), axis=0,
                              return_inverse=True)
    node = inverse.reshape(e, t)
    src, dst = node[:, :-1].ravel(), node[:, 1:].ravel()
    acts = np.asarray(actions, np.float32).reshape(-1, actions.shape[-1])
    moved = src != dst
    src, dst, acts = src[moved], dst[moved], acts[moved]
    # keep the *last* occurrence of each (src, dst): later transitions overwrite earlier ones
    pairs = src * len(keys) + dst
    _, last_rev = np.unique(pairs[::-1], return_index=True)
    keep = np.sort(len(pairs) - 1 - last_rev)
    return MonolithicGraph(keys, src[keep], dst[keep], acts[keep])


def _savez(path: Path, arrays: dict) -> None:
    with open(path, "wb") as f:  # a file object keeps numpy from appending another ".npz"
        np.savez_compressed(f, **arrays)
