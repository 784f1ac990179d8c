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

Parameters: ``graph`` (directory; empty = the shipped ``data/graphs/<env>-<entities>``), ``env``,
``entities`` (oracle | dslate), ``mode`` (service | auto), ``seed``, ``max_retries``, and Alg. 2's
choices: ``preset`` (paper | extended, ``ControlConfig.for_env``) with ``sample``,
``edge_action`` and ``fallback`` overriding it when not empty.
"""
from __future__ import annotations

import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.node_main import run_node
from ha_msgs_py.codecs import CodecError, action_to_json, action_to_msg, msg_to_entities, msg_to_status, stamp_ns

from .control import ControlConfig, HAPolicy
from .graph import load_graph
from .methods import default_graph_dir
from ha_msgs_py.errors import OperationError, UsageError

__all__ = ["NotReady", "PlannerNode", "main"]

_PARAMS = {"env": "block-rearrange", "graph": "", "entities": "oracle", "mode": "service", "seed": 0,
           "max_retries": 3, "preset": "paper", "sample": "", "edge_action": "", "fallback": ""}


class NotReady(ValueError):
    """No fresh (current, goal) pair to act on; the message says what is missing or stale."""


class PlannerNode(Node):
    """Alg. 2 as a ROS node (module docstring). ``**kwargs`` go to Node (e.g. ``context=``)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("planner", **kwargs)
        for name, default in _PARAMS.items():
            self.declare_parameter(name, default)
        self._policy: HAPolicy | None = None
        self._current = self._goal = self._status = None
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
        return SetParametersResult(successful=True)

    # ---- inputs --------------------------------------------------------------------------------
    def _on_entities(self, which: str, msg: PointCloud2) -> None:
        try:
            value = (stamp_ns(msg), msg_to_entities(msg))
        except CodecError as exc:
            self.get_logger().error(f"{which} slot states dropped: {exc}")
            return
        setattr(self, f"_{which}", value)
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
        self.get_logger().info(f"action for observation {cs}: {np.round(action, 3).tolist()} {extra}")


def main(args=None) -> int:
    """``ros2 run ha_planner planner --ros-args -p mode:=auto``."""
    return run_node(PlannerNode, "planner", args)


if __name__ == "__main__":
    sys.exit(main())
