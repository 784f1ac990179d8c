"""An error budget for learned entities (issue #26): where a dSLATE step leaves the oracle's.

On one simulator state, Alg. 2 is explained twice (``HAPolicy.explain``): on dSLATE entities with
the dSLATE graph (the episode's own step) and, as a shadow that never acts, on oracle entities
with the oracle graph. Both are read in *object* terms (:func:`view`), so that two graphs with
unrelated node numbers can be compared:

* a slot's object: the object whose tokens its attention covers most (dSLATE; ground truth
  decides for scoring only), slot k = object k (oracle);
* a node's place: the env's place key (cell, (column, level), or x-y point) of the node's mean
  point, :func:`node_points` (the pick and place points of the transitions leaving and
  entering it, weighted by their counts);
* a move: the object an action picks (``env.object_at``) and what its place does
  (:func:`move_of`).

A dSLATE step **differs** when its move is none of the oracle's: the moves of every possible
constraint (edge), or of every make-room option, with the same object picked and the same
landing (block-rearrange: the cell; block-stack: the column; either: a refused place; tabletop:
within the env's ``goal_threshold`` in x-y; :func:`reference`). Where the oracle itself falls
back to a random action there is no reference (``no-reference``). A differing step goes to the
first stage (:data:`STAGES`, in Alg. 2's order) whose output differs, see :func:`attribute`.

Shapes: K slots, N objects, M nodes.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ha_perception.metrics import cover_slots
from ha_planner.control import Explanation
from ha_planner.graph import TransitionGraph

__all__ = ["STAGES", "OUTCOMES", "View", "slot_objects", "node_points", "place_key", "same_key",
           "move_of", "view", "reference", "attribute"]

#: the stages of a step, in the order a differing step is attributed to them
STAGES = ("align", "bind-current", "bind-goal", "select-constraint", "filter", "edge-action",
          "fallback")
#: every outcome of a step: the same move, a stage, or no oracle reference
OUTCOMES = ("same",) + STAGES + ("no-reference",)


@dataclass(frozen=True)
class View:
    """One path's step in object terms; arrays are [N], indexed by object.

    ``chosen``: the object whose goal constraint the decision took (edge, path) or whose current
    entity it moves (room); -1 for none (random, or a slot that covers no object).
    ``aligned[o]``: align paired o's goal slot with o's current slot. ``cur_key`` / ``goal_key``:
    place keys of the nodes o's current entity and goal constraint bound to (None: no slot).
    ``satisfied[o]``: both bound to one node. ``possible[o]``: select-constraint could take o.
    ``blocked[o]``: the tests of select-constraint that reject o (``Explanation.filters``);
    ``needs[o]``: how many precondition nodes the graph keeps for o's goal node;
    ``needed_by[o]``: how many nodes keep o's current node as a precondition (support).
    """

    source: str
    chosen: int
    aligned: np.ndarray
    cur_key: list
    goal_key: list
    satisfied: np.ndarray
    possible: np.ndarray
    blocked: list | None = None  # [N] names of the filters that reject o
    needs: np.ndarray | None = None  # [N] precondition nodes of o's goal node in the graph
    needed_by: np.ndarray | None = None  # [N] nodes whose precondition holds o's current node


def slot_objects(attn: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """attn [K, T] slot attention, masks [N, T] object token coverage -> [K] object per slot.

    Each object goes to the slot with the most attention mass on its tokens; a slot that wins no
    object is -1, one that wins two or more is -2 (it stands for no one object).
    """
    attn = np.asarray(attn, np.float64)
    owner = cover_slots(attn[None], np.asarray(masks, np.float64)[None])[0]  # [N]
    out = np.full(attn.shape[0], -1, np.int64)
    for o, k in enumerate(owner):
        out[k] = o if out[k] == -1 else -2
    return out


def node_points(graph: TransitionGraph) -> np.ndarray:
    """[M, 3]: each node's mean pick and place point, weighted by its leaving and entering
    transitions (the place a node stands for)."""
    src = graph.node_src_count.astype(np.float64)[:, None]
    dst = graph.node_dst_count.astype(np.float64)[:, None]
    total = np.maximum(src + dst, 1.0)
    return (src * graph.node_pick + dst * graph.node_place) / total


def place_key(env, point: np.ndarray):
    """Where ``point`` puts an object in ``env``: a cell index (block-rearrange), (column,
    level) (block-stack), else the x-y point (tabletop, compared within goal_threshold)."""
    p = np.asarray(point, np.float64)
    if hasattr(env, "nearest_cell"):
        return int(env.nearest_cell(p))
    if hasattr(env, "column_x"):
        return (int(np.argmin(np.abs(env.column_x - p[0]))),
                int(np.argmin(np.abs(env.level_z - p[2]))))
    return p[:2].copy()


def same_key(a, b, tol: float) -> bool:
    """Place keys a and b name the same place (points: within ``tol``); None matches nothing."""
    if a is None or b is None:
        return False
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.linalg.norm(np.asarray(a) - np.asarray(b)) <= tol)
    return a == b


def move_of(env, positions: np.ndarray, action: np.ndarray) -> tuple[int, object]:
    """(object picked, landing key) of ``action`` in the state ``positions`` [N, 3].

    The landing key is what the place does: on block-rearrange the cell, on block-stack the
    column (a cube falls onto the top of a stack, whatever free level was aimed at), and
    ``"no-op"`` where the env refuses the place (an occupied cell or level, a full column, the
    cube's own cell or column); on tabletop the x-y point the object goes to.
    """
    a = np.asarray(action, np.float64)
    pos = np.asarray(positions, np.float64)
    obj = int(env.object_at(a[:3]))
    land = a[:3] + a[3:]
    if getattr(env, "place", None) == "displacement" and obj >= 0:
        land = pos[obj] + a[3:]
    key = place_key(env, land)
    if hasattr(env, "nearest_cell"):
        held = {int(env.nearest_cell(p)) for p in pos}
        return obj, "no-op" if key in held else key
    if hasattr(env, "column_x"):
        cols = np.abs(pos[:, :1] - env.column_x[None]).argmin(1)
        q, level = key
        height = int((cols == q).sum())
        own = obj >= 0 and cols[obj] == q
        return obj, "no-op" if own or level < height or height >= env.max_height else q
    return obj, key


def view(explanation: Explanation, graph: TransitionGraph, cur_obj: np.ndarray,
         goal_obj: np.ndarray, num_objects: int, key: Callable) -> View:
    """One explained step (``HAPolicy.explain`` on ``graph``, the policy's) in object terms.

    ``cur_obj`` / ``goal_obj`` [K]: the object of each current / goal slot (-1, -2: none).
    ``key(point)``: the env's place key.
    """
    ex, g = explanation, graph
    scene, possible, perm, decision = ex.scene, ex.possible, ex.perm, ex.decision
    points = node_points(g)
    n = num_objects
    blocked, needs, needed_by = [()] * n, np.zeros(n, np.int64), np.zeros(n, np.int64)
    aligned, sat, poss = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
    cur_key, goal_key = [None] * n, [None] * n
    cur_of = np.asarray(cur_obj)[perm]  # object of the current slot aligned to goal slot k
    for o in range(n):
        ks = np.flatnonzero(np.asarray(goal_obj) == o)
        if not len(ks):
            continue
        k = int(ks[0])
        aligned[o] = cur_of[k] == o
        cur_key[o], goal_key[o] = key(points[scene.i[k]]), key(points[scene.j[k]])
        sat[o], poss[o] = scene.i[k] == scene.j[k], possible[k]
        needs[o] = int(g.precondition[scene.j[k]].sum())
        needed_by[o] = int(g.precondition[:, scene.i[k]].sum())
        blocked[o] = tuple(name for name, ok in ex.filters.items() if not ok[k])
    chosen = -1
    if decision.k is not None:
        chosen = int(goal_obj[decision.k] if decision.source in ("edge", "path")
                     else cur_of[decision.k])
    return View(decision.source, max(chosen, -1), aligned, cur_key, goal_key, sat, poss, blocked,
                needs, needed_by)


def reference(explanation: Explanation) -> tuple[str, list[np.ndarray]]:
    """The acceptable actions of an explained (oracle) step: ("edge", the action of every
    possible constraint), ("room", the action of every make-room option) or ("random", [])."""
    if explanation.possible.any():
        return "edge", list(explanation.edge_actions.values())
    if explanation.room_actions:
        return "room", list(explanation.room_actions.values())
    return "random", []


def _refused(key) -> bool:
    return isinstance(key, str) and key == "no-op"


def _filter_detail(d: View, o: View, obj: int, tol: float) -> str:
    """Which oracle tests reject ``obj``, and whether dSLATE sees the other entities (its
    context) elsewhere: misaligned or bound to a node of another place."""
    names = "+".join(o.blocked[obj]) if o.blocked is not None else ""
    others = [x for x in range(len(d.aligned)) if x != obj]
    moved = any(not d.aligned[x] or not same_key(d.cur_key[x], o.cur_key[x], tol)
                for x in others)
    bare = d.needs is not None and o.needs is not None and d.needs[obj] < o.needs[obj]
    carried = (d.needed_by is not None and o.needed_by is not None
               and d.needed_by[obj] < o.needed_by[obj])
    return (f"oracle rejects by {names or '?'}"
            + ("; dSLATE goal node has fewer preconditions" if bare else "")
            + ("; dSLATE current node is a precondition of fewer nodes" if carried else "")
            + ("; context differs" if moved else ""))


def attribute(d: View, o: View, d_move: tuple, ref_kind: str, ref_moves: list[tuple],
              tol: float) -> tuple[str, str]:
    """(outcome, detail) of one dSLATE step against the oracle's reference (module doc).

    ``d`` / ``o``: the dSLATE and oracle views; ``d_move``: the dSLATE move (object, key);
    ``ref_moves``: the oracle's acceptable moves. Stages, first to differ wins: align (the
    constraint's goal slot is paired with another object's current slot, or covers none),
    bind-current / bind-goal (a node of another place than the oracle's), select-constraint (a
    constraint the oracle sees satisfied), filter (the oracle's filters forbid it), edge-action
    (an allowed constraint, a wrong pick or landing), fallback (both fell back, different moves).
    A dSLATE fallback where the oracle had constraints goes to the earliest stage that removed
    each of the oracle's candidates.
    """
    if ref_kind == "random":
        return "no-reference", ""
    if any(d_move[0] == m[0] and same_key(d_move[1], m[1], tol) for m in ref_moves):
        return "same", ""

    def entity_stage(obj: int) -> str | None:
        if obj < 0 or not d.aligned[obj]:
            return "align"
        if not same_key(d.cur_key[obj], o.cur_key[obj], tol):
            return "bind-current"
        if not same_key(d.goal_key[obj], o.goal_key[obj], tol):
            return "bind-goal"
        return None

    if d.source in ("edge", "path"):
        obj = d.chosen
        stage = entity_stage(obj)
        if stage == "align":
            return stage, ("goal slot covers no one object" if obj < 0
                           else "paired with another object's slot")
        if stage is not None:
            return stage, ""
        if ref_kind == "edge" and o.possible[obj]:
            return "edge-action", ("pick" if d_move[0] != obj else
                                   "place refused" if _refused(d_move[1]) else "place")
        if o.satisfied[obj]:
            return "select-constraint", ""
        return "filter", _filter_detail(d, o, obj, tol)
    if ref_kind == "edge":  # dSLATE found nothing possible where the oracle did
        stages = [entity_stage(int(x)) or "filter" for x in np.flatnonzero(o.possible)]
        return min(stages, key=STAGES.index), f"dslate {d.source}"
    return "fallback", f"dslate {d.source}"
