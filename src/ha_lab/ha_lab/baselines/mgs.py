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
from pathlib import Path

import numpy as np

from ha_msgs_py.entities import Entities
from ha_msgs_py.errors import UsageError
from ha_planner.shipped import default_graph_dir

from ..eval.methods import MethodSpec
from ..shipped import default_baseline_dir
from .monolithic import MonolithicGraph, PlanResult, build_monolithic_graph, set_keys

__all__ = ["MGSAgent", "MGSMethod", "build_mgs_graph", "default_mgs_dir", "entity_keys",
           "ha_graph_checksum"]


def entity_keys(ha_graph, entities: Entities) -> np.ndarray:
    """Monolithic keys of entity sets [..., K, ...] -> [..., K]: bind every present slot, sort.

    A present slot beyond the reach of its nearest node (HA's ``bindable`` with the graph's
    context reach, as for preconditions) gets the id M, "near no node": the background slot
    binds to whichever cell its mask resembles most, which changes with the scene and would
    otherwise merge different scenes into one node.
    """
    from ha_planner.build import bind, bindable

    nodes, dist = bind(entities.state(ha_graph.representation), ha_graph.centroids,
                       ha_graph.meta.bind_metric)
    build = ha_graph.meta.build
    near = bindable(nodes, dist, ha_graph.node_radius, build.context_radius_scale,
                    build.context_min_radius)
    ids = np.where(near, nodes, ha_graph.num_nodes)
    return set_keys(ids, entities.present(build.min_present))


def build_mgs_graph(ha_graph, chunks: Iterable) -> MonolithicGraph:
    """MGS's graph over dataset videos, with every slot bound to HA's per-entity clusters.

    Args:
        ha_graph: HA's ``TransitionGraph`` (centroids, representation and bind metric, Table 6).
        chunks: :class:`ha_planner.build.TransitionChunk` videos
            (``entity_sources.dataset_chunks()``), entities [C, T, K, ...] from the same entity
            source as HA's graph, actions [C, T-1, 6].
    """
    keys, actions = [], []
    for chunk in chunks:
        if len(chunk.entities.batch_shape) != 2:
            raise UsageError(f"entities must be videos [C, T, K, ...], got "
                             f"{chunk.entities.batch_shape}")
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

    def __init__(self, graph: MonolithicGraph, ha_graph, source,
                 random_action: Callable[[], np.ndarray]) -> None:
        self.graph, self.ha_graph, self.source, self.random_action = (
            graph, ha_graph, source, random_action)
        self.stats: Counter = Counter()
        self.last: PlanResult | None = None

    def reset(self, obs: dict, info: dict) -> None:
        self.source.reset()

    def act(self, obs: dict, info: dict) -> np.ndarray:
        current, goal = self.source(obs, info)
        self.last = self.graph.plan(entity_keys(self.ha_graph, current),
                                    entity_keys(self.ha_graph, goal))
        self.stats[self.last.status] += 1
        if self.last.action is None:
            return np.asarray(self.random_action(), np.float32)
        return self.last.action.astype(np.float32)


def default_mgs_dir(env: str, entities: str) -> Path:
    """Where ``ha baseline build-mgs`` puts the MGS graph:
    ``data/baselines/<env>/mgs-<entities>/``."""
    return default_baseline_dir(env, f"mgs-{entities}")


def ha_graph_checksum(directory: str | os.PathLike) -> str:
    """The npz checksum HA's graph.json records, which ties an MGS graph to its HA graph."""
    return str(json.loads((Path(directory) / "graph.json").read_text()).get("npz_sha256", ""))


class MGSMethod:
    """``mgs`` for the harness. spec: ``graph`` HA's graph dir, ``entities`` oracle | dslate,
    ``checkpoint`` the dSLATE checkpoint; options ``mgs_graph`` (default
    :func:`default_mgs_dir`)."""

    def __init__(self, spec: MethodSpec) -> None:
        from ha_planner.graph_files import load_graph

        from ..eval.entity_sources import CheckedSource, make_entity_source

        ha_dir = Path(spec.graph) if spec.graph else default_graph_dir(spec.env, spec.entities)
        if not ha_dir.exists():
            raise UsageError(f"MGS binds to HA's clusters, but there is no HA graph at {ha_dir}; "
                             f"pass --graph")
        self.ha_graph = load_graph(ha_dir)
        CheckedSource.check_graph(self.ha_graph, spec.entities, str(ha_dir))  # HA's gate, at once
        mgs_dir = Path(spec.options.get("mgs_graph") or default_mgs_dir(spec.env, spec.entities))
        rebuild = (f"`ha baseline build-mgs --env {spec.env} --entities {spec.entities} --graph "
                   f"{ha_dir} "
                   f"--out {mgs_dir}`")
        if not (mgs_dir / "mgs.json").exists():
            raise UsageError(f"no MGS graph at {mgs_dir}; build it with {rebuild}")
        made = json.loads((mgs_dir / "mgs.json").read_text())
        if made.get("entities") != spec.entities:
            raise UsageError(f"{mgs_dir} was built on {made.get('entities')} entities, not "
                             f"{spec.entities}; "
                             f"build one with {rebuild}")
        if made.get("ha_graph_sha256") != ha_graph_checksum(ha_dir):
            raise UsageError(f"{mgs_dir} was built on another HA graph than {ha_dir}; rebuild it "
                             f"with {rebuild}")
        self.graph = MonolithicGraph.load(mgs_dir)
        source = make_entity_source(spec.entities, spec.env, spec.num_slots, spec.checkpoint,
                                    device=spec.device)
        self.source = CheckedSource(source, self.ha_graph, spec.entities, str(ha_dir))  # HA's gate

    def make_agent(self, env, seed: int) -> MGSAgent:
        env.action_space.seed(int(seed))
        return MGSAgent(self.graph, self.ha_graph, self.source, env.action_space.sample)


def build_mgs(spec: MethodSpec) -> MGSMethod:
    return MGSMethod(spec)
