"""``planner`` node: newest (current, goal) slot states -> a pick-and-place action (Alg. 2 l.5-14).

Keeps the newest current and goal slot states and the episode status (all latched, so a restarted
planner picks up mid-episode at once). ``ha/select_action`` (std_srvs/Trigger) answers with the
action for the newest pair as JSON (``ha_msgs_py.codecs.action_to_json``: pick, place, the stamps
it was chosen for, and Alg. 2's decision); no standard service returns a PoseArray, and a Trigger
needs no build step. With ``mode:=auto`` the node also publishes the action on the action topic
once per new observation, until the status says the episode is over.

Never on a stale pair: once a status is known, the current slot states must carry the status's
observation stamp and the goal slot states its goal stamp (the sim bridge checks the action's
stamp again). When the sim bridge refuses an action for the newest observation, auto mode tries
again (up to ``max_retries`` times: sampling and the fallback may choose differently). When Alg. 2
finds no possible transition the paper takes a random env action; this node knows no env, so it
replays a uniformly drawn recorded edge action of the graph instead (one that lies on the table).

Slot states must match the graph: the latched entities info (``EntitiesInfo``, from perception or
an oracle sim bridge) must name the source of ``entities`` and of the graph, the checkpoint the
graph was built on (when the graph records one), and the widths (Dz, Ds, N) of the messages; a
graph's state width (N for attn graphs, Ds for s graphs) must match too. Anything else is refused
and its reason logged once; the planner keeps the last good pair and goes on. Slot states and the
info travel on different topics: whenever the info or the graph changes, the newest slot states
are checked again (taken if they fit now; an accepted pair that no longer fits is dropped). Before
any info has arrived only the graph's widths are checked (and a pair whose widths differ waits).

Parameters (``ros2 param describe /planner <name>``): ``graph`` (directory; empty = the shipped
``data/graphs/<env>-<entities>``), ``env``, ``entities`` (dslate | oracle; dslate by default, like
the sim bridge), ``mode`` (service | auto; switching to auto acts at once), ``seed``,
``max_retries``, and Alg. 2's choices: ``preset`` (paper | extended, ``ControlConfig.for_env``)
with ``sample``, ``edge_action`` and ``fallback`` overriding it when not empty. Each chosen action
is logged at DEBUG (``--ros-args --log-level planner:=debug``).
"""
from __future__ import annotations

import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import (
    CodecError,
    EntitiesInfo,
    action_to_json,
    action_to_msg,
    msg_to_entities,
    msg_to_entities_info,
    msg_to_status,
    stamp_ns,
)
from ha_msgs_py.errors import OperationError, UsageError
from ha_msgs_py.node_main import run_node
from ha_msgs_py.params import declare_all

from .control import ControlConfig, HAPolicy
from .graph import load_graph
from .node_params import PARAMS
from .shipped import default_graph_dir

__all__ = ["NotReady", "PARAMS", "PlannerNode", "main"]

_PARAMS = {name: p.default for name, p in PARAMS.items()}


class NotReady(ValueError):
    """No fresh (current, goal) pair to act on; the message says what is missing or stale."""


class PlannerNode(Node):
    """Alg. 2 as a ROS node (module docstring). ``**kwargs`` go to Node (e.g. ``context=``)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("planner", **kwargs)
        declare_all(self, PARAMS)
        self._policy: HAPolicy | None = None
        self._current = self._goal = self._status = None
        self._info: EntitiesInfo | None = None  # what makes the slot states (latched by their source)
        self._logged: set[str] = set()  # refusal reasons already logged
        self._latest: dict[str, tuple] = {}  # newest decoded slot states per stream (accepted or not)
        self._kick = None  # one-shot timer: check the pair again and act, once new parameters are stored
        self._acted = -1  # stamp of the last observation an action was published for
        self._retries = 0  # re-tries after refusals of that observation
        self._status_stamp = self._answered = -1  # stamp of the newest status / of the one acted on
        self._check(self._values())  # bad mode / entities / control choices: refuse to start
        try:
            self._policy = self._load(self._values())
        except (OSError, ValueError) as exc:
            self.get_logger().error(f"no transition graph: {exc}; set the `graph` parameter to a good one")
        self._pub = self.create_publisher(PoseArray, topics.ACTION, qos.ACTION)
        for which, topic in (("current", topics.CURRENT_ENTITIES), ("goal", topics.GOAL_ENTITIES)):
            self.create_subscription(PointCloud2, topic, lambda m, w=which: self._on_entities(w, m), qos.LATCHED)
        self.create_subscription(DiagnosticArray, topics.EPISODE_STATUS, self._on_status, qos.LATCHED)
        self.create_subscription(String, topics.ENTITIES_INFO, self._on_info, qos.LATCHED)
        self.create_service(Trigger, topics.SELECT_ACTION_SERVICE, self._on_select)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    # ---- graph and parameters ------------------------------------------------------------------
    def _values(self, changes: dict | None = None) -> dict:
        return {name: self.get_parameter(name).value for name in _PARAMS} | dict(changes or {})

    @staticmethod
    def _check(p: dict) -> ControlConfig:
        if p["mode"] not in ("service", "auto"):
            raise UsageError(f"mode must be service or auto, got {p['mode']!r}")
        if p["entities"] not in ("oracle", "dslate"):
            raise UsageError(f"entities must be oracle or dslate, got {p['entities']!r}")
        if p["max_retries"] < 0:
            raise UsageError(f"max_retries must be >= 0, got {p['max_retries']}")
        choices = {k: p[k] or None for k in ("sample", "edge_action", "fallback")}  # empty: the preset's
        return ControlConfig.for_env(p["env"], p["preset"], **choices)

    def _load(self, p: dict) -> HAPolicy:
        config = self._check(p)
        path = p["graph"] or default_graph_dir(p["env"], p["entities"])
        graph = load_graph(path, p["env"])
        built = graph.meta.entities
        if built is not None and built != p["entities"]:
            raise UsageError(f"graph {path} was built on {built} entities, but entities is {p['entities']!r}")
        rng = np.random.default_rng(p["seed"])
        policy = HAPolicy(graph, config, random_action=lambda: graph.edge_action[rng.integers(graph.num_edges)],
                          seed=p["seed"])
        self.get_logger().info(f"graph loaded from {path}: {graph.num_nodes} nodes, {graph.num_edges} edges")
        return policy

    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        try:
            self._check(self._values(changes))
            if set(changes) - {"mode", "max_retries"}:  # anything else changes the graph or the policy
                self._policy = self._load(self._values(changes))
        except (OSError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if self._kick is None:
            # the new values are stored after this callback returns: a new graph or source checks
            # the slot states again, and `mode:=auto` acts at once, from a one-shot timer
            self._kick = self.create_timer(0.001, self._after_parameters)
        return SetParametersResult(successful=True)

    def _after_parameters(self) -> None:
        self.destroy_timer(self._kick)
        self._kick = None
        self._recheck()

    def _refuse(self, reason: str) -> None:
        """Log a refusal once per distinct reason (the same bad input keeps coming on a latched topic)."""
        if reason not in self._logged:
            self._logged.add(reason)
            self.get_logger().error(reason)

    def _mismatch(self, entities) -> str | None:
        """Why slot states cannot be planned on with this graph and source (None if they can)."""
        if self._info is not None:
            if self._info.source != self.get_parameter("entities").value:
                return (f"slot states come from {self._info.source}, but this planner plans on "
                        f"{self.get_parameter('entities').value} entities")
            wrong = self._info.mismatch(entities)
            if wrong:
                return wrong
        if self._policy is None:
            return None
        meta = self._policy.graph.meta
        sha = meta.checkpoint_sha
        if sha and self._info is not None and self._info.checkpoint and self._info.checkpoint != sha:
            return (f"slot states come from dSLATE weights {self._info.checkpoint}, but the graph was built on "
                    f"{sha} ({self._info.checkpoint_path})")
        rep = self._policy.graph.representation
        width = entities.attn.shape[-1] if rep == "attn" else entities.s.shape[-1]
        want = self._policy.graph.centroids.shape[-1]
        if width != want:
            return f"slot states have {rep} of width {width}, but the graph's nodes have {want}"
        widths = meta.entity_widths
        got = {"z": entities.z.shape[-1], "s": entities.s.shape[-1], "attn": entities.attn.shape[-1]}
        if widths and any(widths[k] != got[k] for k in got):
            return f"slot states have widths {got}, but the graph was built on {widths}"
        return None

    # ---- inputs --------------------------------------------------------------------------------
    def _on_info(self, msg: String) -> None:
        try:
            self._info = msg_to_entities_info(msg)
        except CodecError as exc:
            self._refuse(f"entities info dropped: {exc}")
            return
        # slot states and their info travel on different topics, so states that came first are
        # checked again: a refused one may fit now, an accepted one may not any more
        self._recheck()

    def _on_entities(self, which: str, msg: PointCloud2) -> None:
        try:
            value = (stamp_ns(msg), msg_to_entities(msg))
        except CodecError as exc:
            self._refuse(f"{which} slot states refused: {exc}")
            return
        self._latest[which] = value
        wrong = self._mismatch(value[1])
        if wrong:  # keep planning on the last good pair
            self._refuse(f"{which} slot states refused: {wrong}")
            return
        self._store(which, value)
        self._maybe_act()

    def _store(self, which: str, value) -> None:
        if which == "current":
            self._current = value
        else:
            self._goal = value

    def _recheck(self) -> None:
        """After new info or a new graph: take the newest slot states if they fit now, and drop an
        accepted pair that no longer fits (with no info yet, only the graph's widths are checked)."""
        for which in ("current", "goal"):
            latest = self._latest.get(which)
            accepted = self._current if which == "current" else self._goal
            if latest is not None and self._mismatch(latest[1]) is None:
                self._store(which, latest)
            elif accepted is not None:
                wrong = self._mismatch(accepted[1])
                if wrong:
                    self._refuse(f"{which} slot states dropped: {wrong}")
                    self._store(which, None)
        self._maybe_act()

    def _on_status(self, msg: DiagnosticArray) -> None:
        try:
            self._status, self._status_stamp = msg_to_status(msg), stamp_ns(msg)
        except CodecError as exc:
            self.get_logger().error(f"episode status dropped: {exc}")
            return
        self._maybe_act()

    # ---- Alg. 2 --------------------------------------------------------------------------------
    def _fresh_pair(self):
        if self._policy is None:
            raise OperationError("no transition graph loaded; set the `graph` parameter")
        if self._current is None or self._goal is None:
            raise NotReady("waiting for current and goal slot states")
        (cs, current), (gs, goal), status = self._current, self._goal, self._status
        if status is not None and (cs != status.observation_stamp_ns or gs != status.goal_stamp_ns):
            raise NotReady(f"stale slot states: observation {cs} / goal {gs}, episode has "
                           f"{status.observation_stamp_ns} / {status.goal_stamp_ns}")
        if current.num_slots != goal.num_slots:
            raise NotReady(f"goal has {goal.num_slots} slots but the observation {current.num_slots}: "
                           "perceive both with the same num_slots")
        widths = {k: (getattr(goal, k).shape[-1], getattr(current, k).shape[-1]) for k in ("z", "s", "attn")}
        if any(g != c for g, c in widths.values()):  # logged: auto mode waits quietly on NotReady
            self._refuse(why := f"goal and observation slot states differ in (goal, observation) widths {widths}")
            raise NotReady(why)
        return cs, current, gs, goal

    def _choose(self) -> tuple[np.ndarray, int, int, dict]:
        cs, current, gs, goal = self._fresh_pair()
        action, d = self._policy.act(current, goal)
        return action, cs, gs, {"source": d.source, "constraint": d.k, "edge": [d.i, d.j]}

    def _on_select(self, request, response):
        try:
            action, cs, gs, extra = self._choose()
            response.message, response.success = action_to_json(action, cs, gs, **extra), True
        except (ValueError, RuntimeError) as exc:  # NotReady and CodecError are ValueErrors
            response.message, response.success = str(exc), False
        return response

    def _maybe_act(self) -> None:
        s = self._status
        if self.get_parameter("mode").value != "auto" or s is None or s.done:
            return
        if self._acted == s.observation_stamp_ns:  # acted on it already: again only after a new refusal
            refused = s.action_status.startswith("rejected") and self._status_stamp != self._answered
            if not refused or self._retries >= self.get_parameter("max_retries").value:
                return
            self._retries += 1
        else:
            self._retries = 0
        self._answered = self._status_stamp
        try:
            action, cs, gs, extra = self._choose()
        except NotReady:
            return  # the rest of the pair is on its way
        except (ValueError, RuntimeError) as exc:
            self.get_logger().error(f"no action for observation {s.observation_stamp_ns}: {exc}",
                                    throttle_duration_sec=5.0)
            return
        self._acted = cs
        self._pub.publish(action_to_msg(action, cs))
        self.get_logger().debug(f"action for observation {cs}: {np.round(action, 3).tolist()} {extra}")


def main(args=None) -> int:
    """``ros2 run ha_planner planner --ros-args -p mode:=auto``."""
    return run_node(PlannerNode, "planner", args)


if __name__ == "__main__":
    sys.exit(main())
