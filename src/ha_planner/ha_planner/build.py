"""Building the transition graph from a buffer of entity-set videos (paper Alg. 1, Appx. B.2).

    isolate      k = argmax_k' d(s_t^k', s_{t+1}^k')                       (Alg. 1 l.6)
    cluster      K-means over all isolated states before and after         (Alg. 1 l.9)
    bind         nearest centroid by the bind metric                        (Alg. 1 l.13)
    create-edge  graph.edges[i, j] <- a_t, overwriting in buffer order      (Alg. 1 l.15)
    precondition for each destination j, the nodes that context entities
                 occupied every time an entity arrived at j                 (Appx. B.3)

The buffer is streamed twice in chunks (isolate + cluster, then bind the context), so memory
holds only the isolated states, and the precondition counts are [M, M] whatever the number of
transitions.

Shapes:
    C  episodes in a chunk    T  frames per episode    K  slots    D  state width
    P  transitions            M  nodes                 A  action width (6)
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

import numpy as np

from ha_msgs_py.entities import Entities, object_slots
from ha_msgs_py.errors import UsageError

from .action_model import fit_node_maps, node_bounds
from .graph import TransitionGraph
from .graph_meta import GraphConfig, GraphMeta
from .grouped import group_mean, group_quantile
from .kmeans import KMeansConfig, KMeansResult, kmeans, nearest, rowwise_distance
from .preconditions import PreconditionCounts

__all__ = ["TransitionChunk", "isolate", "cluster", "bind", "create_edge", "bindable",
           "build_graph", "build_graph_from_arrays"]


@dataclass(frozen=True)
class TransitionChunk:
    """C videos of entity sets and their actions: entities [C, T, K, ...], actions [C, T-1, A].

    ``moved`` [C, T-1] (optional) is the ground-truth moved object; it is compared with isolate
    only when ``slot_is_object`` (oracle slots are in object order; learned slots are not).
    """

    entities: Entities
    actions: np.ndarray
    moved: np.ndarray | None = None
    slot_is_object: bool = False


def isolate(s_t: np.ndarray, s_t1: np.ndarray,
            metric: str = "cosine") -> tuple[np.ndarray, np.ndarray]:
    """Alg. 1 l.6: the entity whose state changed most. s_t, s_t1 [P, K, D] -> (k [P], d [P])."""
    d = rowwise_distance(s_t, s_t1, metric)  # [P, K]
    k = d.argmax(axis=1)
    return k, d[np.arange(len(k)), k]


def cluster(states: np.ndarray, config: GraphConfig) -> KMeansResult:
    """Alg. 1 l.9: K-means over the isolated states (before and after together). [Q, D]."""
    kc = KMeansConfig(num_clusters=config.num_clusters, metric=config.metrics[1],
                      max_iter=config.max_iter,
                      restarts=config.restarts, seed=config.seed,
                      max_fit_points=config.max_fit_points)
    return kmeans(states, kc)


def bind(states: np.ndarray, centroids: np.ndarray, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """Alg. 1 l.13 / Alg. 2 l.12: nearest node. states [..., D] -> (nodes [...], distances
    [...])."""
    states = np.asarray(states)
    lead = states.shape[:-1]
    nodes, dist = nearest(states.reshape(-1, states.shape[-1]), centroids, metric)
    return nodes.reshape(lead), dist.reshape(lead)


def bindable(nodes: np.ndarray, dist: np.ndarray, radius: np.ndarray, scale: float,
             min_radius: float) -> np.ndarray:
    """Whether each bound entity lies within its node's reach: nodes, dist [...] -> [...] bool.

    Reach is ``max(scale * radius[node], min_radius)``; the paper binds unconditionally, which
    is the limit scale -> inf. Used for context entities (preconditions) here and in control.
    """
    return np.asarray(dist) <= np.maximum(scale * np.asarray(radius)[np.asarray(nodes)],
                                          min_radius)


def create_edge(src: np.ndarray, dst: np.ndarray, actions: np.ndarray, num_nodes: int) -> dict:
    """Alg. 1 l.15 for a whole buffer: src, dst [P] (buffer order), actions [P, A].

    Returns ``edge_src, edge_dst [E]``, ``edge_action [E, A]`` (the last action per pair: later
    transitions overwrite earlier ones, as the paper), ``edge_action_mean`` and ``edge_count``.
    """
    key = np.asarray(src, np.int64) * num_nodes + np.asarray(dst, np.int64)
    uniq, inverse, count = np.unique(key, return_inverse=True, return_counts=True)
    last = np.zeros(len(uniq), dtype=np.int64)
    np.maximum.at(last, inverse, np.arange(len(key)))
    sums = np.stack([np.bincount(inverse, weights=actions[:, a], minlength=len(uniq))
                     for a in range(actions.shape[1])], axis=1)
    return {"edge_src": (uniq // num_nodes).astype(np.int32),
            "edge_dst": (uniq % num_nodes).astype(np.int32),
            "edge_action": actions[last].astype(np.float32),
            "edge_action_mean": (sums / count[:, None]).astype(np.float32), "edge_count": count}


def _flat(chunk: TransitionChunk, rep: str) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                     np.ndarray]:
    """A chunk's transitions: (s_t, s_t+1 [P, K, D], attn_t+1 [P, K, N], actions [P, A])."""
    st = chunk.entities.state(rep)
    c, t, k = st.shape[:3]
    if chunk.actions.shape[:2] != (c, t - 1):
        raise UsageError(f"actions {chunk.actions.shape} do not match {c} videos of {t} frames")
    attn = chunk.entities.attn[:, 1:].reshape(c * (t - 1), k, -1)
    return (st[:, :-1].reshape(c * (t - 1), k, -1), st[:, 1:].reshape(c * (t - 1), k, -1), attn,
            chunk.actions.reshape(c * (t - 1), -1).astype(np.float32))


def _isolate_pass(chunks: Iterable[TransitionChunk], config: GraphConfig) -> dict:
    """Pass 1: isolate the moved entity of every transition and keep its states and the action."""
    rep, metric = config.representation, config.metrics[0]
    out = {"before": [], "after": [], "attn0": [], "attn1": [], "actions": [], "k": [], "ok": []}
    hits = checked = 0
    for chunk in chunks:
        e = chunk.entities
        out.setdefault("widths", {"z": int(e.z.shape[-1]), "s": int(e.s.shape[-1]),
                                  "attn": int(e.attn.shape[-1])})
        s0, s1, _, actions = _flat(chunk, rep)
        k, change = isolate(s0, s1, metric)
        ok = change > config.min_change
        rows = np.arange(len(k))[ok]
        out["before"].append(s0[rows, k[ok]])
        out["after"].append(s1[rows, k[ok]])
        if rep != "attn":  # the mean attention mask per node (Fig. 3a) needs the masks too
            attn = chunk.entities.attn
            p, slots = len(k), attn.shape[-2]
            out["attn0"].append(attn[:, :-1].reshape(p, slots, -1)[rows, k[ok]])
            out["attn1"].append(attn[:, 1:].reshape(p, slots, -1)[rows, k[ok]])
        out["actions"].append(actions[ok])
        out["k"].append(k)
        out["ok"].append(ok)
        if chunk.moved is not None and chunk.slot_is_object:
            moved = np.asarray(chunk.moved).reshape(-1)
            hits += int((k == moved)[moved >= 0].sum())
            checked += int((moved >= 0).sum())
    if not out["k"]:
        raise UsageError("the buffer holds no transitions")
    widths = out.pop("widths")
    out = {key: np.concatenate(v) if v else None for key, v in out.items()}
    out["widths"] = widths
    out["isolate_accuracy"] = hits / checked if checked else None
    return out


def _context_pass(chunks: Iterable[TransitionChunk], iso: dict, dst: np.ndarray,
                  centroids: np.ndarray,
                  radius: np.ndarray, config: GraphConfig) -> PreconditionCounts:
    """Pass 2: bind the context entities after each kept transition and count them per
    destination."""
    counts = PreconditionCounts(len(centroids))
    lo = done = 0
    for chunk in chunks:
        _, s1, attn1, _ = _flat(chunk, config.representation)
        n = len(s1)
        k, ok = iso["k"][lo:lo + n], iso["ok"][lo:lo + n]
        if len(k) != n:
            raise RuntimeError("the buffer changed between the two passes of build_graph")
        nodes, dist = bind(s1[ok], centroids, config.metrics[2])  # [P', K]
        present = object_slots(attn1[ok], config.min_present, config.background_fraction)
        near = bindable(nodes, dist, radius, config.context_radius_scale,
                        config.context_min_radius)
        context = present & near & (np.arange(s1.shape[1])[None, :] != k[ok][:, None])
        counts.update(dst[done:done + int(ok.sum())], np.where(context, nodes, -1))
        lo, done = lo + n, done + int(ok.sum())
    if lo != len(iso["k"]):
        raise RuntimeError("the buffer changed between the two passes of build_graph")
    return counts


def build_graph(chunks: Callable[[], Iterable[TransitionChunk]], config: GraphConfig,
                meta: dict | None = None) -> TransitionGraph:
    """Alg. 1 over a buffer that ``chunks()`` streams (called twice; it must yield the same data).

    ``meta`` adds where the entities came from (:class:`GraphMeta` fields: env, entities, data,
    data_meta, checkpoint, num_slots, checkpoint_sha) to what the build records.
    """
    t0 = time.perf_counter()
    iso = _isolate_pass(chunks(), config)
    if len(iso["actions"]) == 0:
        raise UsageError("no transition in the buffer changed any entity (nothing to isolate)")
    states = np.concatenate([iso["before"], iso["after"]])  # cluster before and after together
    result = cluster(states, config)
    centroids = result.centroids
    m, p = len(centroids), len(iso["actions"])
    nodes, dist = bind(states, centroids, config.metrics[2])
    src, dst = nodes[:p], nodes[p:]
    edges = create_edge(src, dst, iso["actions"], m)
    pick_points = iso["actions"][:, :3]
    place_points = iso["actions"][:, :3] + iso["actions"][:, 3:]
    pick, n_src = group_mean(src, pick_points, m)
    place, n_dst = group_mean(dst, place_points, m)
    masks = (states if config.representation == "attn"
             else np.concatenate([iso["attn0"], iso["attn1"]]))
    attn_sum, n_all = group_mean(nodes, masks, m)
    radius = group_quantile(nodes, dist, m, config.radius_quantile)
    counts = _context_pass(chunks(), iso, dst, centroids, radius, config)
    rng = np.random.default_rng(config.seed)
    sample = rng.choice(len(states), size=min(config.sample_size, len(states)), replace=False)
    iso_m, clu_m, bind_m = config.metrics
    info = {
        "representation": config.representation, "isolate_metric": iso_m, "cluster_metric": clu_m,
        "bind_metric": bind_m, "num_clusters": config.num_clusters, "num_nodes": m,
        "transitions": int(len(iso["k"])), "transitions_used": p,
        "transitions_unchanged": int((~iso["ok"]).sum()),
        "isolate_accuracy": iso["isolate_accuracy"], "distinct_states": result.distinct,
        "kmeans_inertia": result.inertia, "kmeans_iterations": result.iterations,
        "build_seconds": round(time.perf_counter() - t0, 3), "config": asdict(config),
        "entity_widths": iso["widths"],  # (Dz, Ds, N) of the entities the graph was built on
    } | dict(meta or {})
    return TransitionGraph(
        centroids=centroids, **edges, node_count=n_all,
        node_radius=radius,
        node_src_count=n_src, node_dst_count=n_dst,
        node_pick=pick / np.maximum(n_src, 1)[:, None],
        node_place=place / np.maximum(n_dst, 1)[:, None],
        node_pick_map=fit_node_maps(src, iso["before"], pick_points, m, config.map_ridge),
        node_place_map=fit_node_maps(dst, iso["after"], place_points, m, config.map_ridge),
        node_pick_bounds=(None if config.point_quantile is None
                          else node_bounds(src, pick_points, m, config.point_quantile)),
        node_place_bounds=(None if config.point_quantile is None
                           else node_bounds(dst, place_points, m, config.point_quantile)),
        precondition=counts.result(config.precondition_support),
        node_mean_attn=(attn_sum / np.maximum(n_all, 1)[:, None]).astype(np.float16),
        sample_states=states[sample].astype(np.float16), sample_labels=nodes[sample],
        meta=GraphMeta.from_json(info, source="build_graph's meta"))


def build_graph_from_arrays(entities: Entities, actions: np.ndarray, config: GraphConfig,
                            moved: np.ndarray | None = None, slot_is_object: bool = False,
                            chunk_episodes: int = 2048,
                            meta: dict | None = None) -> TransitionGraph:
    """Alg. 1 on in-memory videos: entities [E, T, K, ...], actions [E, T-1, A], moved [E, T-1]."""
    e = entities.batch_shape[0] if entities.batch_shape else 0
    if len(entities.batch_shape) != 2:
        raise UsageError(f"entities must be [E, T, K, ...] videos, got batch shape "
                         f"{entities.batch_shape}")

    def chunks():
        for lo in range(0, e, chunk_episodes):
            sl = slice(lo, lo + chunk_episodes)
            yield TransitionChunk(entities[sl], np.asarray(actions)[sl],
                                  None if moved is None else np.asarray(moved)[sl], slot_is_object)
    return build_graph(chunks, config, meta)

