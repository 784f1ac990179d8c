"""Action selection with the transition graph (paper Alg. 2, Appx. B.3).

    align              Hungarian matching of current to goal entities on Euclidean z distances
    select-constraint  filter (edge exists, precondition holds, not yet satisfied: i != j),
                       rank by d(s_t^k, s_g^k), sample k from a Categorical over those distances
    bind               both ends to nodes; return graph.edges[i, j].action
    fallback           no possible transition: a random action (paper)

Slots that attend to more than half of the image (the background) and empty slots are no
constraints. Beyond the paper, as options (the ``paper`` preset keeps the published choices):

* ``sample="argmax"`` (the alternative Appx. B.3 discusses);
* edge actions ``mean`` (of the edge's transitions), ``factored`` (node i's mean pick point,
  node j's mean place point: any observed source reaches any observed destination) and
  ``regressed`` (factored, with per-node state -> point maps, :mod:`ha_planner.action_model`);
* the ``respect_support``, ``free_destination`` and ``require_settled`` filters (scene.py);
* the ``shortest_path`` and ``make_room`` fallbacks (fallback.py);
* ``bind_tolerance``: ignore entities that lie near no node;
* ``same_place``: nodes whose mean points lie this close are one place (places.py).

``ControlConfig.for_env(env, "extended")`` turns on what the oracle evaluations showed to be
needed (regressed actions, the three filters, make-room), and where preconditions hold, one
place per place (``same_place``), which learned graphs need (issue #26; the measurements are in
``data/graphs/README.md``).

``HAPolicy.act`` takes one step; ``HAPolicy.explain`` returns the stages of that step
(:class:`Explanation`) from the same body, without changing the policy (the error budget,
``benchmarks/bench_error_budget.py``, reads them).

Shapes: K slots, Dz identity width, D state width, M nodes, A action width (6).
"""
from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from ha_msgs_py.entities import MIN_TOKENS, Entities
from ha_msgs_py.envs import ENVS
from ha_msgs_py.errors import OperationError, UsageError
from ha_msgs_py.vocabulary import EDGE_ACTIONS, FALLBACKS, PRESETS, SAMPLES

from .action_model import apply_node_map
from .build import bind, bindable
from .fallback import ShortestPaths, choose_move, room_options
from .graph import TransitionGraph
from .kmeans import rowwise_distance
from .places import merge_places, place_representatives
from .scene import (
    BoundScene,
    edge_exists,
    free_destination,
    precondition_ok,
    settled_support,
    supporting,
)

__all__ = ["ControlConfig", "Decision", "Explanation", "align", "HAPolicy", "PLACE_INSET"]

#: the extended preset's ``place_inset`` (m) per entity source where goals touch the workspace's
#: edge: robogym's grid puts each box on its cell's corner, so tabletop-rearrange's first row and
#: column of goals lie on the edge; learned states regress points less exactly than the oracle's
#: (chosen on --seed 1: data/graphs/README.md)
PLACE_INSET = {"tabletop-rearrange": {"oracle": 0.002, "dslate": 0.01}}


@dataclass(frozen=True)
class ControlConfig:
    """Alg. 2's choices; every default is the paper's unless noted."""

    sample: str = "categorical"  # Appx. B.3 "Sampling"; "argmax" is the alternative it discusses
    use_preconditions: bool = True  # Appx. B.3 "Filtering"; for_env turns it off for *-rearrange
    # "last" (paper), "mean" of the edge's actions, "factored", "regressed"
    edge_action: str = "last"
    fallback: str = "random"  # "random" (paper), "shortest_path" or "make_room" (fallback.py)
    rank_metric: str | None = None  # None: the graph's isolate metric (Appx. B.3 "Ranking")
    # fewer tokens of attention: empty slot (None: Entities.present's)
    min_present: float | None = None
    bind_tolerance: float | None = None  # reach scale for current/goal entities; None binds all
    respect_support: bool = False  # an entity carrying another (scene.supporting) cannot move
    free_destination: bool = False  # a destination another entity holds is impossible
    # a destination must rest on settled entities (scene.settled_support)
    require_settled: bool = False
    # nodes whose mean points lie within this many metres are one place (places.py); None or 0
    # (``--option same_place=0``): every node is its own place
    same_place: float | None = None
    # metres a regressed place point moves toward the middle of the dataset's workspace on each
    # axis (not in the paper): a goal whose footprint touches the workspace edge (robogym puts
    # each box on its cell's corner) is then not missed by a map's micrometres; None or 0: none
    place_inset: float | None = None

    @classmethod
    def for_env(cls, env: str, preset: str = "paper", entities: str | None = None,
                **overrides) -> "ControlConfig":
        """Choices for an env; ``overrides`` (None values ignored) win.

        ``paper``: Alg. 2 as published, with preconditions only where entities depend on each
        other (block-stack, Appx. B.3). ``extended``: regressed edge actions, the support /
        free-destination / settled-support filters and the make-room fallback (see scene.py,
        fallback.py), which the oracle evaluations motivate (data/graphs/README.md), and
        :data:`PLACE_INSET` for the ``entities`` source where goals touch the workspace's edge.
        """
        if preset not in PRESETS:
            raise UsageError(f"preset must be one of {PRESETS}, got {preset!r}")
        spec = ENVS.get(env)  # an unknown env filters by none (its graph's loader refuses it)
        base = {"use_preconditions": spec is not None and spec.preconditions}
        if preset == "extended":
            base |= {"edge_action": "regressed", "respect_support": True, "free_destination": True,
                     "require_settled": True, "fallback": "make_room"}
            if base["use_preconditions"]:  # chosen on --seed 1 tasks (data/graphs/README.md)
                base["same_place"] = 0.02
            if env in PLACE_INSET:  # the graph's entity source (None: dSLATE, the stack's)
                base["place_inset"] = PLACE_INSET[env][entities or "dslate"]
        return cls(**(base | {k: v for k, v in overrides.items() if v is not None}))

    def __post_init__(self) -> None:
        for name, value, allowed in (("sample", self.sample, SAMPLES),
                                     ("edge_action", self.edge_action, EDGE_ACTIONS),
                                     ("fallback", self.fallback, FALLBACKS)):
            if value not in allowed:
                raise UsageError(f"{name} must be one of {allowed}, got {value!r}")
        for name in ("same_place", "place_inset"):
            value = getattr(self, name)
            if value is not None and not 0 <= value < float("inf"):
                raise UsageError(f"{name} must be a distance >= 0 or None, got {value}")


@dataclass(frozen=True)
class Decision:
    """What Alg. 2 did on one step (for logs, the ROS node and tests)."""

    source: str  # "edge", "path", "room" (make_room) or "random"
    perm: np.ndarray  # [K] current slot aligned to each goal slot
    k: int | None = None  # goal slot chosen by select-constraint
    i: int | None = None  # node of h_t^k
    j: int | None = None  # node of h_g^k
    path: tuple[int, ...] = ()  # nodes from i to j when source == "path"
    candidates: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # [K] possible
    probs: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [K] selection probabilities


@dataclass(frozen=True)
class Explanation:
    """The stages of one Alg. 2 step (:meth:`HAPolicy.explain`); [K] arrays are indexed by goal
    slot, the current slots permuted by ``perm``.

    align: ``goal_on`` [K] the goal slots that carry a constraint (present, object-like), and
    ``perm`` [K]. bind: ``scene`` (nodes i, j [K] of h_t^k and h_g^k, ``on``, ``held``) and
    ``states`` (s_t, s_g [K, D]). filter: ``filters``, each test of select-constraint by name
    ("valid": a present, unsatisfied constraint within reach; "edge", "precondition", "support",
    "settled", "free" as configured) -> [K] pass flags; ``possible`` [K] passes them all.
    select-constraint: ``weights`` [K] (the ranking distances), ``decision.k`` and
    ``decision.probs``. edge action: ``edge_actions``, the action [A] of every possible
    constraint k. fallback: ``room_actions``, the action [A] of every (entity, node) move
    make-room could take (where it is the fallback and nothing is possible). The step:
    ``decision`` and ``action`` [A] (None for the random fallback, which explain never draws).
    """

    goal_on: np.ndarray
    perm: np.ndarray
    scene: BoundScene
    states: tuple[np.ndarray, np.ndarray]
    filters: dict[str, np.ndarray]
    possible: np.ndarray
    weights: np.ndarray
    decision: Decision
    action: np.ndarray | None
    edge_actions: dict[int, np.ndarray] = field(default_factory=dict)
    room_actions: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)


def align(current: Entities, goal: Entities, goal_mask: np.ndarray | None = None) -> np.ndarray:
    """Alg. 2 l.5-8: perm [K] such that ``current.permute(perm)`` slot k matches goal slot k.

    The Hungarian algorithm minimises the summed Euclidean distance between identities z
    (Appx. B.3). Only goal slots in ``goal_mask`` (default: all) take part; the other goal slots
    (empty, or unconstrained in the partial setting) receive the left-over current slots.
    """
    kg, kc = goal.num_slots, current.num_slots
    if kg != kc:
        raise UsageError(f"current and goal need the same number of slots, got {kc} and {kg}")
    rows = np.arange(kg) if goal_mask is None else np.flatnonzero(np.asarray(goal_mask, bool))
    perm = np.full(kg, -1, dtype=np.int64)
    if len(rows):
        r, c = linear_sum_assignment(cdist(goal.z[rows], current.z))
        perm[rows[r]] = c
    perm[perm < 0] = np.setdiff1d(np.arange(kc), perm[perm >= 0])
    return perm


class HAPolicy:
    """Alg. 2 over a :class:`TransitionGraph`: ``act(current, goal) -> (action [A], Decision)``,
    and ``explain(current, goal) -> Explanation``, the stages of that step.

    Args:
        graph: the transition graph (with ``config.same_place``, ``self.graph`` is its copy with
            preconditions over places, and entities bind to their node's place representative).
        config: :class:`ControlConfig`.
        random_action: draws the fallback action (the env's ``action_space.sample``).
        seed: seeds the Categorical over constraints (and the make-room choice).
    """

    def __init__(self, graph: TransitionGraph, config: ControlConfig = ControlConfig(),
                 random_action: Callable[[], np.ndarray] | None = None,
                 seed: int | None = None) -> None:
        self.config = config
        self._rep = None
        if config.same_place:  # None or 0: every node is its own place
            self._rep = place_representatives(graph, config.same_place)
            graph = merge_places(graph, self._rep)
        self.graph = graph
        self.random_action = random_action
        self.rng = np.random.default_rng(seed)
        build = graph.meta.build
        self._reach = (float(build.context_radius_scale), float(build.context_min_radius))
        self._background = float(build.background_fraction)
        self._min_present = MIN_TOKENS if config.min_present is None else config.min_present
        self._paths = ShortestPaths(graph) if config.fallback == "shortest_path" else None
        data = graph.meta.data_meta or {}
        low, high = data.get("workspace_low"), data.get("workspace_high")
        #: x-y middle of the dataset's workspace (place_inset), None where it is not recorded
        self._middle = (None if low is None or high is None else
                        (np.asarray(low, np.float64)[:2] + np.asarray(high, np.float64)[:2]) / 2)

    # ---- Alg. 2 --------------------------------------------------------------------------
    def act(self, current: Entities, goal: Entities) -> tuple[np.ndarray, Decision]:
        """One step of Alg. 2: the action [A] and what decided it."""
        step = self._step(current, goal, self.rng, explain=False)
        return step.action, step.decision

    def explain(self, current: Entities, goal: Entities) -> Explanation:
        """The stages of the step :meth:`act` would take on (current, goal), from the same body.

        It changes nothing: the draws come from a copy of the policy's generator (so ``act`` on
        the same pair next chooses the same), and the random fallback's action is not drawn.
        """
        return self._step(current, goal, copy.deepcopy(self.rng), explain=True)

    def _step(self, current: Entities, goal: Entities, rng: np.random.Generator,
              explain: bool) -> Explanation:
        g, cfg = self.graph, self.config
        goal_on = self._objects(goal)
        perm = align(current, goal, goal_on)  # l.5-8
        cur = current.permute(perm)
        s_t, s_g = cur.state(g.representation), goal.state(g.representation)
        scene, valid = self._bind(cur, s_t, s_g, goal_on)  # l.12 for every k at once
        weights = rowwise_distance(s_t, s_g, cfg.rank_metric or g.meta.isolate_metric)
        tests = {"valid": valid} | self.filters(scene, scene.j)
        possible = _passes(tests)
        room: list[tuple[int, np.ndarray]] = []
        if possible.any():  # l.10: select-constraint = filter, rank, sample
            k, probs = self._sample(weights, possible, rng)
            action = self._edge_action(scene.i[k], scene.j[k], s_t[k], s_g[k])
            decision = Decision("edge", perm, k, int(scene.i[k]), int(scene.j[k]),
                                candidates=possible, probs=probs)
        else:
            action, decision, room = self._fallback(scene, valid, weights, perm, possible, s_t,
                                                    rng, explain)
        edges, rooms = {}, {}
        if explain:  # the alternatives the step had, each through the same edge action
            edges = {int(k): self._edge_action(scene.i[k], scene.j[k], s_t[k], s_g[k])
                     for k in np.flatnonzero(possible)}
            rooms = {(int(b), int(d)): self._edge_action(scene.i[b], int(d), s_src=s_t[b])
                     for b, dests in room for d in dests}
        return Explanation(goal_on, perm, scene, (s_t, s_g), tests, possible, weights, decision,
                           action, edges, rooms)

    def filters(self, scene: BoundScene, dest: np.ndarray) -> dict[str, np.ndarray]:
        """[K] pass flags of each test the configured filters apply to the transitions
        i[k] -> dest[k] (Appx. B.3, scene.py), by name."""
        g, cfg = self.graph, self.config
        tests = {"edge": edge_exists(g, scene.i, dest, self._factored)}
        if cfg.use_preconditions:
            tests["precondition"] = precondition_ok(g, dest, scene.others)
            if cfg.respect_support:
                tests["support"] = ~supporting(g, scene)
            if cfg.require_settled:  # resting on an entity that must move means moving again
                tests["settled"] = settled_support(g, scene, dest)
        if cfg.free_destination:
            tests["free"] = free_destination(scene, dest)
        return tests

    def possible(self, scene: BoundScene, dest: np.ndarray) -> np.ndarray:
        """[K]: the transitions i[k] -> dest[k] the configured filters allow (Appx. B.3)."""
        return _passes(self.filters(scene, dest))

    def _objects(self, ent: Entities) -> np.ndarray:
        """[K]: the slots that stand for an object (not empty, not the background, which
        attends to most of the image): the only constraints and entities Alg. 2 plans on."""
        return ent.holds_object(self._min_present, self._background)

    def _bind(self, cur: Entities, s_t: np.ndarray, s_g: np.ndarray, goal_on: np.ndarray):
        g, cfg = self.graph, self.config
        i, di = bind(s_t, g.centroids, g.meta.bind_metric)
        j, dj = bind(s_g, g.centroids, g.meta.bind_metric)
        present = self._objects(cur)
        on = present & bindable(i, di, g.node_radius, *self._reach)
        near = None
        if cfg.bind_tolerance is not None:
            near = (bindable(i, di, g.node_radius, cfg.bind_tolerance, self._reach[1])
                    & bindable(j, dj, g.node_radius, cfg.bind_tolerance, self._reach[1]))
        if self._rep is not None:  # the place of the nearest node
            i, j = self._rep[i], self._rep[j]
        scene = BoundScene.make(i, j, on, goal_on, g.num_nodes)
        valid = goal_on & present & (i != j)
        if near is not None:
            valid &= near
        return scene, valid

    def _fallback(self, scene, valid, weights, perm, possible, states, rng,
                  explain) -> tuple[np.ndarray | None, Decision, list[tuple[int, np.ndarray]]]:
        """(action, decision, the make-room options it chose among, ``room_options``' (entity,
        nodes) pairs: [] unless make-room ran)."""
        cfg = self.config
        if cfg.fallback == "shortest_path":
            hop = self._paths.first_hops(scene, valid)
            hop_ok = (hop >= 0) & self.possible(scene, np.maximum(hop, 0))
            if hop_ok.any():
                k, probs = self._sample(weights, hop_ok, rng)
                path = self._paths.path(int(scene.i[k]), int(scene.j[k]))
                return self._edge_action(scene.i[k], hop[k], s_src=states[k]), Decision(
                    "path", perm, k, int(scene.i[k]), int(scene.j[k]), path, hop_ok, probs), []
        if cfg.fallback == "make_room":
            options = room_options(self.graph, scene, self._factored, cfg.use_preconditions)
            move = choose_move(options, rng)
            if move is not None:
                b, dest = move
                return self._edge_action(scene.i[b], dest, s_src=states[b]), Decision(
                    "room", perm, b, int(scene.i[b]), dest, candidates=possible), options
        decision = Decision("random", perm, candidates=possible)
        if explain:  # what the fallback is, not a draw from the env's action space
            return None, decision, []
        if self.random_action is None:
            raise OperationError("no possible transition and no random_action to fall back on")
        return np.asarray(self.random_action(), np.float32), decision, []

    # ---- sampling and actions --------------------------------------------------------------
    def _sample(self, weights: np.ndarray, mask: np.ndarray,
                rng: np.random.Generator) -> tuple[int, np.ndarray]:
        """Appx. B.3 "Sampling": k ~ Categorical(p ∝ d(s_t^k, s_g^k)) over the candidates."""
        w = np.where(mask, np.maximum(weights, 0.0), 0.0)
        if w.sum() <= 0:  # all candidates look satisfied to the metric: choose among them evenly
            w = mask.astype(np.float64)
        probs = w / w.sum()
        if self.config.sample == "argmax":
            return int(np.argmax(w)), probs
        return int(rng.choice(len(w), p=probs)), probs

    @property
    def _factored(self) -> bool:
        """Factored and regressed actions compose any seen source with any seen destination."""
        return self.config.edge_action in ("factored", "regressed")

    def _edge_action(self, i: int, j: int, s_src: np.ndarray | None = None,
                     s_dst: np.ndarray | None = None) -> np.ndarray:
        """Alg. 2 l.14: graph.edges[i, j].action, or a pick/place composed from nodes i and j.

        ``regressed`` evaluates the nodes' state -> point maps at the entity's current state
        ``s_src`` and at its goal state ``s_dst`` (the nodes' mean points where a state is None),
        held inside the nodes' boxes of points where the graph keeps them.
        """
        g, how = self.graph, self.config.edge_action
        if how in ("factored", "regressed"):
            pick, place = g.node_pick[i], g.node_place[j]
            if how == "regressed":
                if s_src is not None:
                    pick = apply_node_map(g.node_pick_map, i, s_src, g.node_pick_bounds)
                if s_dst is not None:
                    place = apply_node_map(g.node_place_map, j, s_dst, g.node_place_bounds)
                    if self.config.place_inset and self._middle is not None:
                        place = place.copy()
                        place[:2] -= np.sign(place[:2] - self._middle) * self.config.place_inset
            return np.concatenate([pick, place - pick]).astype(np.float32)
        e = g.edge_index[i, j]
        return (g.edge_action if how == "last" else g.edge_action_mean)[e].copy()


def _passes(tests: dict[str, np.ndarray]) -> np.ndarray:
    """[K]: passes every test of ``tests`` (name -> [K] bool)."""
    ok = None
    for flags in tests.values():
        ok = flags if ok is None else ok & flags
    return ok
