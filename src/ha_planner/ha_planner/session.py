"""The planner's state between messages, without ROS: the newest (current, goal) slot states,
the episode status, the compatibility gate and auto mode's retry budget (Alg. 2 l.5-14 on a pair).
``ha_planner.node`` drives :class:`PlannerSession` from its callbacks.

Never on a stale pair: once a status is known, the current slot states must carry the status's
observation stamp and the goal slot states its goal stamp (the sim bridge checks the action's
stamp again). When the sim bridge refuses an action for the newest observation, auto mode tries
again (up to ``max_retries`` times: sampling and the fallback may choose differently). When Alg. 2
finds no possible transition the paper takes a random env action; the planner knows no env, so it
replays a uniformly drawn recorded edge action of the graph instead (one that lies on the table).

Slot states must match the graph: the latched entities info (``EntitiesInfo``, from perception or
an oracle sim bridge) must name the source of ``entities`` and of the graph, the checkpoint the
graph was built on (when the graph records one), and the widths (Dz, Ds, N) of the messages; a
graph's state width (N for attn graphs, Ds for s graphs) must match too. Anything else is refused
and its reason logged once; the planner keeps the last good pair and goes on. Slot states and the
info travel on different topics: whenever the info or the graph changes, the newest slot states
are checked again (taken if they fit now; an accepted pair that no longer fits is dropped). Before
any info has arrived only the graph's widths are checked (and a pair whose widths differ waits).
:func:`check_compatible` is that gate alone; the eval harness runs it on its entity source too
(``ha_lab.eval.entity_sources.CheckedSource``).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ha_msgs_py.entities import Entities
from ha_msgs_py.errors import OperationError

from .control import HAPolicy
from .graph import TransitionGraph

if TYPE_CHECKING:
    from ha_msgs_py.entities_info import EntitiesInfo

__all__ = ["Choice", "NotReady", "PlannerSession", "check_compatible"]

_STREAMS = ("current", "goal")


class NotReady(ValueError):
    """No fresh (current, goal) pair to act on; the message says what is missing or stale."""


@dataclass(frozen=True)
class Choice:
    """Alg. 2's action [6] for the pair stamped (observation, goal), and its decision."""

    action: np.ndarray
    observation_stamp_ns: int
    goal_stamp_ns: int
    decision: dict  # {"source", "constraint", "edge"}, as the action JSON carries it


def check_compatible(graph: TransitionGraph | None, info: EntitiesInfo | None, entities: Entities,
                     source: str) -> str | None:
    """Why ``entities`` cannot be planned on with ``graph`` (None if they can).

    ``source`` is the source the planner plans on (oracle | dslate); ``info`` what the slot
    states' source announced (None: not known yet, so only the graph is checked). Checked: the
    announced source and widths, the dSLATE weights the graph was built on (when it records
    them), the graph's state width (N for attn graphs, Ds for s graphs) and its recorded widths.
    """
    if info is not None:
        if info.source != source:
            return (f"slot states come from {info.source}, but this planner plans on {source} "
                    "entities")
        wrong = info.mismatch(entities)
        if wrong:
            return wrong
    if graph is None:
        return None
    sha = graph.meta.checkpoint_sha
    if sha and info is not None and info.checkpoint and info.checkpoint != sha:
        return (f"slot states come from dSLATE weights {info.checkpoint}, but the graph was built "
                f"on {sha} ({info.checkpoint_path})")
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

    def refuse(self, reason: str) -> None:
        """Report ``reason`` unless it was reported before."""
        if reason not in self._logged:
            self._logged.add(reason)
            self._report(reason)

    def mismatch(self, entities: Entities) -> str | None:
        """:func:`check_compatible` with this session's graph, info and source."""
        graph = self.policy.graph if self.policy else None
        return check_compatible(graph, self.info, entities, self.source)

    # ---- inputs --------------------------------------------------------------------------------
    def on_info(self, info: EntitiesInfo) -> None:
        """New entities info: slot states that came first are checked again (:meth:`recheck`)."""
        self.info = info
        self.recheck()

    def on_entities(self, which: str, stamp: int, entities: Entities) -> bool:
        """New slot states on ``which`` stream (current | goal); whether they were taken (a
        refused one is reported, and the last good pair is kept)."""
        self._latest[which] = (stamp, entities)
        wrong = self.mismatch(entities)
        if wrong:
            self.refuse(f"{which} slot states refused: {wrong}")
            return False
        self._store(which, (stamp, entities))
        return True

    def on_status(self, status, stamp: int) -> None:
        """The newest episode status (``EpisodeStatus``) and its message stamp."""
        self.status, self._status_stamp = status, stamp

    def recheck(self) -> None:
        """After new info or a new graph: take the newest slot states if they fit now, and drop an
        accepted pair that no longer fits (with no info yet, only the graph's widths are
        checked)."""
        for which in _STREAMS:
            latest = self._latest.get(which)
            accepted = self.current if which == "current" else self.goal
            if latest is not None and self.mismatch(latest[1]) is None:
                self._store(which, latest)
            elif accepted is not None:
                wrong = self.mismatch(accepted[1])
                if wrong:
                    self.refuse(f"{which} slot states dropped: {wrong}")
                    self._store(which, None)

    def _store(self, which: str, value) -> None:
        if which == "current":
            self.current = value
        else:
            self.goal = value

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
        """Alg. 2 on the fresh pair (:meth:`fresh_pair` raises when there is none)."""
        cs, current, gs, goal = self.fresh_pair()
        action, d = self.policy.act(current, goal)
        return Choice(action, cs, gs, {"source": d.source, "constraint": d.k, "edge": [d.i, d.j]})

    def should_act(self, max_retries: int) -> bool:
        """Auto mode: whether to choose an action now. Once per new observation of a running
        episode, and again after each new refusal of it, at most ``max_retries`` times (sampling
        and the fallback may choose differently); a new observation starts a fresh budget."""
        s = self.status
        if s is None or s.done:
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

    def act(self) -> Choice:
        """:meth:`select` for auto mode, which remembers the observation it acted on."""
        choice = self.select()
        self._acted = choice.observation_stamp_ns
        return choice
