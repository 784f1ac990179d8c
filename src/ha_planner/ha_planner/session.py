"""The planner node's pure core (``ha_planner.node`` drives it): the newest (current, goal) slot
states, the episode status, the compatibility gate and auto mode's retry budget.

Never on a stale pair (the stamps must be the status's) and never while no episode runs. Auto mode
chooses again after a refusal of the sim bridge (up to ``max_retries`` times), and with
``avoid_no_ops`` it does not send again an action the sim just reported as changing nothing
(``ha_msgs_py.envs.NO_EFFECT_STATUSES``): Alg. 2 chooses again, consecutive re-choices counted
against ``max_retries``, then the fallback. That fallback, as Alg. 2's random action, replays a
drawn recorded edge action of the graph (the planner knows no env).

Slot states must fit the graph (:func:`check_compatible`, which ``ha eval`` runs too): a misfit is
refused, its reason logged once, and the last good pair kept; whenever the info or the graph
changes the newest slot states are checked again.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ha_msgs_py.entities import Entities
from ha_msgs_py.envs import NO_EFFECT_STATUSES
from ha_msgs_py.errors import OperationError

from .control import HAPolicy
from .graph import TransitionGraph

if TYPE_CHECKING:
    from ha_msgs_py.entities_info import EntitiesInfo

__all__ = ["Choice", "NotReady", "EpisodeOver", "PlannerSession", "check_compatible",
           "graph_misfit"]

class NotReady(ValueError):
    """No fresh (current, goal) pair to act on; the message says what is missing or stale."""


class EpisodeOver(NotReady):
    """No episode runs: none yet, or the newest one is over."""


@dataclass(frozen=True)
class Choice:
    """Alg. 2's action [6] for the pair stamped (observation, goal), and its decision."""

    action: np.ndarray
    observation_stamp_ns: int
    goal_stamp_ns: int
    decision: dict  # {"source", "constraint", "edge"}, as the action JSON carries it


def graph_misfit(graph: TransitionGraph, source: str) -> str | None:
    """Why ``graph`` cannot plan on ``source`` entities (None if it can), after "graph ..."."""
    built = graph.meta.entities
    return None if built in (None, source) else (f"was built on {built} entities, but entities "
                                                 f"is {source!r}")


def check_compatible(graph: TransitionGraph | None, info: EntitiesInfo | None, entities: Entities,
                     source: str) -> str | None:
    """Why ``entities`` cannot be planned on with ``graph`` (None if they can).

    ``source`` is the source the planner plans on (oracle | dslate); ``info`` what the slot
    states' source announced (None: not known yet, so only the graph is checked). Checked: the
    graph's source (:func:`graph_misfit`), the announced source and widths, the dSLATE weights the
    graph was built on (when it records them), the graph's state width and its recorded widths.
    """
    if graph is not None and (wrong := graph_misfit(graph, source)):
        return f"the graph {wrong}"
    if info is not None and (wrong := info.mismatch(entities, source)):
        return wrong
    if graph is None:
        return None
    if info is not None and (wrong := info.weights_mismatch(graph.meta.checkpoint_sha)):
        return wrong
    rep = graph.representation
    width = entities.attn.shape[-1] if rep == "attn" else entities.s.shape[-1]
    want = graph.centroids.shape[-1]
    if width != want:
        return f"slot states have {rep} of width {width}, but the graph's nodes have {want}"
    widths = graph.meta.entity_widths
    got = {"z": entities.z.shape[-1], "s": entities.s.shape[-1], "attn": entities.attn.shape[-1]}
    if widths and any(widths[k] != got[k] for k in got):
        return f"slot states have widths {got}, but the graph was built on {widths}"
    return None


class PlannerSession:
    """The planner between messages (module doc).

    Args:
        source: the source the graph's slot states come from (oracle | dslate).
        policy: Alg. 2 on the graph (None: no graph loaded).
        refuse: called with each refusal reason, once per distinct reason (the same bad input
            keeps coming on a latched topic).
    """

    def __init__(self, source: str, policy: HAPolicy | None = None,
                 refuse: Callable[[str], None] = lambda reason: None) -> None:
        self.source, self.policy = source, policy
        self.info: EntitiesInfo | None = None  # what makes the slot states (latched by the source)
        self.current = self.goal = None  # the last good (stamp, Entities) per stream
        self.status = None  # the newest EpisodeStatus
        self._report = refuse
        self._logged: set[str] = set()  # refusal reasons already reported
        self._latest: dict[str, tuple] = {}  # newest (stamp, Entities) per stream, accepted or not
        self._acted = -1  # stamp of the last observation an action was chosen for in auto mode
        self._retries = 0  # re-tries after refusals of that observation
        self._status_stamp = self._answered = -1  # stamps of the newest status / the one acted on
        self._sent, self._failed, self._no_ops = None, [], 0  # auto mode: last action, no-ops

    def refuse(self, reason: str) -> None:
        """Report ``reason`` unless it was reported before."""
        if reason not in self._logged:
            self._logged.add(reason)
            self._report(reason)

    def mismatch(self, entities: Entities) -> str | None:
        """:func:`check_compatible` with this session's graph, info and source."""
        graph = self.policy.graph if self.policy else None
        return check_compatible(graph, self.info, entities, self.source)

    def misfit(self, graph: TransitionGraph, source: str) -> str | None:
        """Why the stack's newest slot states (and info) would not fit ``graph`` on ``source``."""
        if self.info is not None and self.info.source != source:  # with or without slot states
            return f"the stack's slot states come from {self.info.source}, not {source}"
        for which, (_, entities) in sorted(self._latest.items()):
            if wrong := check_compatible(graph, self.info, entities, source):
                return f"the newest {which} slot states would not fit: {wrong}"
        return None

    # ---- inputs --------------------------------------------------------------------------------
    def on_info(self, info: EntitiesInfo) -> None:
        """New entities info: slot states that came first are checked again (:meth:`recheck`)."""
        self.info = info
        self.recheck()

    def on_entities(self, which: str, stamp: int, entities: Entities) -> bool:
        """New slot states on ``which`` stream (current | goal); whether they were taken (a
        refused one is reported, and the last good pair is kept)."""
        self._latest[which] = (stamp, entities)
        if wrong := self.mismatch(entities):
            self.refuse(f"{which} slot states refused: {wrong}")
            return False
        setattr(self, which, (stamp, entities))
        return True

    def on_status(self, status, stamp: int) -> None:
        """The newest episode status (``EpisodeStatus``) and its message stamp."""
        self.status, self._status_stamp = status, stamp

    def forget(self) -> None:
        """Drop every slot state: those of an env the stack no longer runs, which no graph of the
        new one would take."""
        self._latest.clear()
        self.current = self.goal = None

    def recheck(self) -> None:
        """After new info or a new graph: take the newest slot states if they fit now, and drop an
        accepted pair that no longer fits (with no info yet, only the graph is checked)."""
        for which in ("current", "goal"):
            latest = self._latest.get(which)
            accepted = self.current if which == "current" else self.goal
            if latest is not None and self.mismatch(latest[1]) is None:
                setattr(self, which, latest)  # the stream's name is its attribute's
            elif accepted is not None and (wrong := self.mismatch(accepted[1])):
                self.refuse(f"{which} slot states dropped: {wrong}")
                setattr(self, which, None)

    # ---- Alg. 2 --------------------------------------------------------------------------------
    def fresh_pair(self) -> tuple[int, Entities, int, Entities]:
        """(observation stamp, current, goal stamp, goal) to plan on; NotReady when there is none:
        missing, stale against the status, or of different slot counts or widths."""
        if self.policy is None:
            raise OperationError("no transition graph loaded; set the `graph` parameter")
        if self.current is None or self.goal is None:
            raise NotReady("waiting for current and goal slot states")
        (cs, current), (gs, goal), status = self.current, self.goal, self.status
        if status is not None and (cs != status.observation_stamp_ns
                                   or gs != status.goal_stamp_ns):
            raise NotReady(f"stale slot states: observation {cs} / goal {gs}, episode has "
                           f"{status.observation_stamp_ns} / {status.goal_stamp_ns}")
        if current.num_slots != goal.num_slots:
            raise NotReady(f"goal has {goal.num_slots} slots but the observation "
                           f"{current.num_slots}: perceive both with the same num_slots")
        widths = {k: (getattr(goal, k).shape[-1], getattr(current, k).shape[-1])
                  for k in ("z", "s", "attn")}
        # reported: auto mode waits quietly on NotReady
        if any(g != c for g, c in widths.values()):
            self.refuse(why := f"goal and observation slot states differ in (goal, observation) "
                               f"widths {widths}")
            raise NotReady(why)
        return cs, current, gs, goal

    def select(self) -> Choice:
        """Alg. 2 on the fresh pair (:meth:`fresh_pair`); EpisodeOver while no episode runs."""
        s = self.status
        if s is not None and s.episode < 0:
            raise EpisodeOver("no episode yet: the sim bridge waits for a reset (ha/reset)")
        if s is not None and s.done:
            how = "solved" if s.terminated else "at its horizon"
            raise EpisodeOver(f"episode {s.episode} is over ({how}, step {s.step}); reset for a "
                              "new task")
        cs, current, gs, goal = self.fresh_pair()
        action, d = self.policy.act(current, goal)
        return Choice(action, cs, gs, {"source": d.source, "constraint": d.k, "edge": [d.i, d.j]})

    def should_act(self, max_retries: int) -> bool:
        """Auto mode: whether to choose an action now. Once per new observation of a running
        episode, and again after each new refusal of it, at most ``max_retries`` times (sampling
        and the fallback may choose differently); a new observation starts a fresh budget."""
        s = self.status
        if s is None or s.done or s.episode < 0:
            return False
        # acted on it already: again only after a new refusal
        if self._acted == s.observation_stamp_ns:
            refused = (s.action_status.startswith("rejected")
                       and self._status_stamp != self._answered)
            if not refused or self._retries >= max_retries:
                return False
            self._retries += 1
        else:
            self._retries = 0
        self._answered = self._status_stamp
        return True

    def act(self, max_retries: int = 0, avoid_no_ops: bool = False) -> Choice:
        """:meth:`select` for auto mode, which remembers the observation it acted on; with
        ``avoid_no_ops`` none the sim said changed nothing in the same scene (module doc)."""
        choice, s = self.select(), self.status
        if s is None or s.action_status not in NO_EFFECT_STATUSES:
            self._failed, self._no_ops = [], 0  # the scene changed (or nothing was sent yet)
        elif self._sent is not None and s.observation_stamp_ns != self._acted:
            self._failed.append(self._sent)  # the scene is as before, and so are its no-ops
        for _ in range(max_retries + 10 if avoid_no_ops and self.policy.random_action else 0):
            if not any(np.allclose(choice.action, f, atol=1e-6) for f in self._failed):
                break  # bounded: a graph of one edge repeats it anyway
            if self._no_ops < max_retries:  # Alg. 2 again: its sampling may differ
                self._no_ops += 1
                choice = self.select()
            else:
                choice = Choice(np.asarray(self.policy.random_action(), np.float32),
                                choice.observation_stamp_ns, choice.goal_stamp_ns,
                                {"source": "no_op_fallback", "constraint": None, "edge": None})
        self._acted, self._sent = choice.observation_stamp_ns, np.array(choice.action)
        return choice
