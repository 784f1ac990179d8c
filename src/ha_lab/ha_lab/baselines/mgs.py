"""Monolithic graph search (MGS): the ablation of HA without factorisation (paper App. C, "MGS").

HA's graph has one node per *entity* state cluster; MGS has one node per *entity-set* state,
so a transition is (s, a, s') over whole sets rather than (s^k, a, s^k') over one entity:

* **node key**: every present slot k of a set (attention mass >= ``min_present`` tokens, as HA's
  context slots; empty slots are left out) is bound to HA's per-entity clusters (the same
  centroids and bind metric, Table 6; a slot near no cluster, such as the background, counts as
  one more "off-graph" state), and the *sorted* tuple of those cluster ids is the set's key.
  Sorting makes the key independent of slot order; identity z is not part of a state, as in HA.
  A set binds to a node only if exactly that multiset of states was seen in the dataset (App. C:
  "that node must contain the exact set of entity states"), so a scene with another number of
  objects, or any unseen combination, does not bind.
* **edges**: each dataset transition (key_t, a_t, key_{t+1}) with key_t ≠ key_{t+1} is an edge
  tagged with a_t; a later transition between the same two nodes overwrites the action (as
  HA's create-edge). Every edge costs 1 (duplicates are merged before ``csr_matrix``, which
  would otherwise sum them), so Dijkstra finds the path with the fewest actions.
* **control**: each step, Dijkstra from the current node to the goal node; the action of the
  path's first edge is returned. When the current or goal set does not bind, when the current
  node already is the goal node, or when no path exists, a random action is taken (as HA does).
  Nodes carry no identity, so the goal node can be reached with objects on each other's goal
  cells; MGS is then "at_goal" and can only act randomly.

Shapes:
    E videos, T frames, K slots, A = 6 action width, V nodes, M edges
"""
from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ha_msgs_py.entities import Entities
from ha_msgs_py.errors import UsageError
from ha_planner.shipped import default_graph_dir

from ..eval.methods import MethodSpec
from ..shipped import default_baseline_dir

__all__ = ["MGSAgent", "MGSMethod", "MonolithicGraph", "PlanResult", "build_mgs_graph", "build_monolithic_graph",
           "default_mgs_dir", "entity_keys", "ha_graph_checksum", "set_keys"]

FORMAT = "ha-mgs-graph/1"


def set_keys(node_ids: np.ndarray, present: np.ndarray | None = None) -> np.ndarray:
    """Per-slot cluster ids [..., K] (and present [..., K] bool) -> monolithic keys [..., K].

    Absent slots become -1; the ids are sorted along K, so the -1 padding comes first.
    """
    ids = np.asarray(node_ids)
    if ids.ndim < 1 or not np.issubdtype(ids.dtype, np.integer):
        raise UsageError(f"node ids must be an integer array [..., K], got {ids.dtype} {ids.shape}")
    if present is not None:
        if np.shape(present) != ids.shape:
            raise UsageError(f"present {np.shape(present)} must match node ids {ids.shape}")
        ids = np.where(present, ids, -1)
    return np.sort(ids.astype(np.int64), axis=-1)


def _compact(key: np.ndarray) -> bytes:
    """A key without its -1 padding, sorted, as bytes: keys of any slot count compare by content."""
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

    def __init__(self, keys: np.ndarray, src: np.ndarray, dst: np.ndarray, actions: np.ndarray) -> None:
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
        """The node of a monolithic key [K] (:func:`set_keys`), or None if the set does not bind."""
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
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(out / "mgs.npz", keys=self.keys, src=self.src, dst=self.dst, actions=self.actions)
        info = {"format": FORMAT, "nodes": self.num_nodes, "edges": self.num_edges, **(meta or {})}
        (out / "mgs.json").write_text(json.dumps(info, indent=2) + "\n")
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
            raise UsageError(f"{path}/mgs.json has format {info.get('format')!r}, expected {FORMAT!r}")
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
        raise UsageError(f"need node_ids [E, T, K] and actions [E, T-1, A], got {ids.shape} and {actions.shape}")
    e, t, k = ids.shape
    keys, inverse = np.unique(set_keys(ids, present).reshape(e * t, k), axis=0, return_inverse=True)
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


# ---- MGS over HA's clusters ----------------------------------------------------------------------
def entity_keys(ha_graph, entities: Entities) -> np.ndarray:
    """Monolithic keys of entity sets [..., K, ...] -> [..., K]: bind every present slot, sort.

    A present slot beyond the reach of its nearest node (HA's ``bindable`` with the graph's
    context reach, as for preconditions) gets the id M, "near no node": the background slot
    binds to whichever cell its mask resembles most, which changes with the scene and would
    otherwise merge different scenes into one node.
    """
    from ha_planner.build import bind, bindable

    nodes, dist = bind(entities.state(ha_graph.representation), ha_graph.centroids, ha_graph.meta.bind_metric)
    build = ha_graph.meta.build
    near = bindable(nodes, dist, ha_graph.node_radius, build.context_radius_scale, build.context_min_radius)
    ids = np.where(near, nodes, ha_graph.num_nodes)
    return set_keys(ids, entities.present(build.min_present))


def build_mgs_graph(ha_graph, chunks: Iterable) -> MonolithicGraph:
    """MGS's graph over dataset videos, with every slot bound to HA's per-entity clusters.

    Args:
        ha_graph: HA's ``TransitionGraph`` (centroids, representation and bind metric, Table 6).
        chunks: :class:`ha_planner.build.TransitionChunk` videos (``entity_sources.dataset_chunks()``),
            entities [C, T, K, ...] from the same entity source as HA's graph, actions [C, T-1, 6].
    """
    keys, actions = [], []
    for chunk in chunks:
        if len(chunk.entities.batch_shape) != 2:
            raise UsageError(f"entities must be videos [C, T, K, ...], got {chunk.entities.batch_shape}")
        keys.append(entity_keys(ha_graph, chunk.entities))
        actions.append(np.asarray(chunk.actions, np.float32))
    if not keys or len({k.shape[1:] for k in keys}) != 1:
        raise UsageError("the buffer must hold videos, all with the same frames and slots")
    return build_monolithic_graph(np.concatenate(keys), np.concatenate(actions))


class MGSAgent:
    """One episode of MGS: Dijkstra over entity-set nodes each step, else a random action.

    ``last.source`` ("path" or "random") feeds the harness's action-source counts; ``stats``
    counts the plan statuses.
    """

    def __init__(self, graph: MonolithicGraph, ha_graph, source, random_action: Callable[[], np.ndarray]) -> None:
        self.graph, self.ha_graph, self.source, self.random_action = graph, ha_graph, source, random_action
        self.stats: Counter = Counter()
        self.last: PlanResult | None = None

    def reset(self, obs: dict, info: dict) -> None:
        self.source.reset()

    def act(self, obs: dict, info: dict) -> np.ndarray:
        current, goal = self.source(obs, info)
        self.last = self.graph.plan(entity_keys(self.ha_graph, current), entity_keys(self.ha_graph, goal))
        self.stats[self.last.status] += 1
        if self.last.action is None:
            return np.asarray(self.random_action(), np.float32)
        return self.last.action.astype(np.float32)


def default_mgs_dir(env: str, entities: str) -> Path:
    """Where ``ha baseline build-mgs`` puts the MGS graph: ``data/baselines/<env>/mgs-<entities>/``."""
    return default_baseline_dir(env, f"mgs-{entities}")


def ha_graph_checksum(directory: str | os.PathLike) -> str:
    """The npz checksum HA's graph.json records, which ties an MGS graph to its HA graph."""
    return str(json.loads((Path(directory) / "graph.json").read_text()).get("npz_sha256", ""))


class MGSMethod:
    """``mgs`` for the harness. spec: ``graph`` HA's graph dir, ``entities`` oracle | dslate,
    ``checkpoint`` the dSLATE checkpoint; options ``mgs_graph`` (default :func:`default_mgs_dir`)."""

    def __init__(self, spec: MethodSpec) -> None:
        from ha_planner.graph import load_graph

        from ..eval.entity_sources import CheckedSource, make_entity_source

        ha_dir = Path(spec.graph) if spec.graph else default_graph_dir(spec.env, spec.entities)
        if not ha_dir.exists():
            raise UsageError(f"MGS binds to HA's clusters, but there is no HA graph at {ha_dir}; pass --graph")
        self.ha_graph = load_graph(ha_dir)
        mgs_dir = Path(spec.options.get("mgs_graph") or default_mgs_dir(spec.env, spec.entities))
        rebuild = (f"`ha baseline build-mgs --env {spec.env} --entities {spec.entities} --graph {ha_dir} "
                   f"--out {mgs_dir}`")
        if not (mgs_dir / "mgs.json").exists():
            raise UsageError(f"no MGS graph at {mgs_dir}; build it with {rebuild}")
        made = json.loads((mgs_dir / "mgs.json").read_text())
        if made.get("entities") != spec.entities:
            raise UsageError(f"{mgs_dir} was built on {made.get('entities')} entities, not {spec.entities}; "
                             f"build one with {rebuild}")
        if made.get("ha_graph_sha256") != ha_graph_checksum(ha_dir):
            raise UsageError(f"{mgs_dir} was built on another HA graph than {ha_dir}; rebuild it with {rebuild}")
        self.graph = MonolithicGraph.load(mgs_dir)
        source = make_entity_source(spec.entities, spec.env, spec.num_slots, spec.checkpoint,
                                    device=spec.device)
        self.source = CheckedSource(source, self.ha_graph, spec.entities, str(ha_dir))  # HA's gate

    def make_agent(self, env, seed: int) -> MGSAgent:
        env.action_space.seed(int(seed))
        return MGSAgent(self.graph, self.ha_graph, self.source, env.action_space.sample)


def build_mgs(spec: MethodSpec) -> MGSMethod:
    return MGSMethod(spec)
