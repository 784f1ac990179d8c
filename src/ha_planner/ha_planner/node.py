"""``planner`` node: newest (current, goal) slot states -> a pick-and-place action (Alg. 2 l.5-14).

Keeps the newest current and goal slot states and the episode status (all latched, so a restarted
planner picks up mid-episode at once). ``ha/select_action`` (std_srvs/Trigger) answers with the
action for the newest pair as JSON (``ha_msgs_py.codecs.action_to_json``: pick, place, the stamps
it was chosen for, and Alg. 2's decision); no standard service returns a PoseArray, and a Trigger
needs no build step. With ``mode:=auto`` the node also publishes the action on the action topic
once per new observation, until the status says the episode is over, each with (while anything
subscribes) markers of the entities, goals and that action (``ha_msgs_py.markers``).

Which pairs it plans on, what it refuses and when it retries is
:class:`ha_planner.session.PlannerSession`'s (``self.session``; see its module for the rules);
this node decodes, publishes and logs.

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

from ha_msgs_py import markers, qos, topics
from ha_msgs_py.codecs import (
    action_to_json,
    action_to_msg,
    msg_to_entities,
    msg_to_status,
    stamp_ns,
)
from ha_msgs_py.entities_info import msg_to_entities_info
from ha_msgs_py.errors import CodecError, UsageError
from ha_msgs_py.node_main import run_node
from ha_msgs_py.params import declare_all

from .control import ControlConfig, HAPolicy
from .graph_files import load_graph
from .node_params import PARAMS, PlannerConfig
from .session import NotReady, PlannerSession
from .shipped import default_graph_dir

__all__ = ["PlannerNode", "main"]

_PARAMS = {name: p.default for name, p in PARAMS.items()}


class PlannerNode(Node):
    """Alg. 2 as a ROS node (module docstring). ``**kwargs`` go to Node (e.g. ``context=``)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("planner", **kwargs)
        declare_all(self, PARAMS)
        # one-shot timer: check the pair again and act, once new parameters are stored
        self._kick = None
        self._check(self._values())  # bad mode / entities / control choices: refuse to start
        #: the slot states, status, checks and retry budget (ha_planner.session)
        self.session = PlannerSession(self.get_parameter("entities").value,
                                      refuse=lambda reason: self.get_logger().error(reason))
        try:
            self.session.policy = self._load(self._values())
        except (OSError, ValueError) as exc:
            self.get_logger().error(f"no transition graph: {exc}; set the `graph` parameter to a "
                                    f"good one")
        self.action_publisher = self.create_publisher(PoseArray, topics.ACTION, qos.ACTION)
        self.marker_publisher = markers.publisher(self)  # ha_msgs_py.markers: what it sees, does
        for which, topic in (("current", topics.CURRENT_ENTITIES), ("goal", topics.GOAL_ENTITIES)):
            self.create_subscription(PointCloud2, topic,
                                     lambda m, w=which: self.on_entities(w, m), qos.LATCHED)
        self.create_subscription(DiagnosticArray, topics.EPISODE_STATUS, self.on_status,
                                 qos.LATCHED)
        self.create_subscription(String, topics.ENTITIES_INFO, self.on_info, qos.LATCHED)
        self.create_service(Trigger, topics.SELECT_ACTION_SERVICE, self.on_select)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    @property
    def rechecking(self) -> bool:
        """Whether a parameter change's re-check of the pair is still to run."""
        return self._kick is not None

    # ---- graph and parameters ------------------------------------------------------------------
    def _values(self, changes: dict | None = None) -> dict:
        return {name: self.get_parameter(name).value for name in _PARAMS} | dict(changes or {})

    @staticmethod
    def _check(p: dict) -> ControlConfig:
        PlannerConfig(**p)  # each value inside its declared choices and range (one-line refusal)
        choices = {k: p[k] or None for k in ("sample", "edge_action", "fallback")}  # "": preset's
        return ControlConfig.for_env(p["env"], p["preset"], **choices)

    def _load(self, p: dict) -> HAPolicy:
        config = self._check(p)
        path = p["graph"] or default_graph_dir(p["env"], p["entities"])
        graph = load_graph(path, p["env"])
        built = graph.meta.entities
        if built is not None and built != p["entities"]:
            raise UsageError(f"graph {path} was built on {built} entities, but entities is "
                             f"{p['entities']!r}")
        rng = np.random.default_rng(p["seed"])
        policy = HAPolicy(graph, config,
                          random_action=lambda: graph.edge_action[rng.integers(graph.num_edges)],
                          seed=p["seed"])
        self.get_logger().info(f"graph loaded from {path}: {graph.num_nodes} nodes, "
                               f"{graph.num_edges} edges")
        return policy

    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        try:
            values = self._values(changes)
            self._check(values)
            # anything else changes the graph or the policy
            if set(changes) - {"mode", "max_retries"}:
                self.session.policy = self._load(values)
        except (OSError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.session.source = values["entities"]
        if self._kick is None:
            # the new values are stored after this callback returns: a new graph or source checks
            # the slot states again, and `mode:=auto` acts at once, from a one-shot timer
            self._kick = self.create_timer(0.001, self._after_parameters)
        return SetParametersResult(successful=True)

    def _after_parameters(self) -> None:
        self.destroy_timer(self._kick)
        self._kick = None
        self.session.recheck()
        self._maybe_act()

    # ---- inputs --------------------------------------------------------------------------------
    def on_info(self, msg: String) -> None:
        try:
            info = msg_to_entities_info(msg)
        except CodecError as exc:
            self.session.refuse(f"entities info dropped: {exc}")
            return
        self.session.on_info(info)
        self._maybe_act()

    def on_entities(self, which: str, msg: PointCloud2) -> None:
        try:
            stamp, entities = stamp_ns(msg), msg_to_entities(msg)
        except CodecError as exc:
            self.session.refuse(f"{which} slot states refused: {exc}")
            return
        if self.session.on_entities(which, stamp, entities):
            self._maybe_act()

    def on_status(self, msg: DiagnosticArray) -> None:
        try:
            status, stamp = msg_to_status(msg), stamp_ns(msg)
        except CodecError as exc:
            self.get_logger().error(f"episode status dropped: {exc}")
            return
        self.session.on_status(status, stamp)
        self._maybe_act()

    # ---- Alg. 2 --------------------------------------------------------------------------------
    def on_select(self, request, response):
        try:
            c = self.session.select()
            response.message = action_to_json(c.action, c.observation_stamp_ns, c.goal_stamp_ns,
                                              **c.decision)
            response.success = True
        except (ValueError, RuntimeError) as exc:  # NotReady and CodecError are ValueErrors
            response.message, response.success = str(exc), False
        return response

    def _maybe_act(self) -> None:
        if self.get_parameter("mode").value != "auto":
            return
        if not self.session.should_act(self.get_parameter("max_retries").value):
            return
        try:
            c = self.session.act()
        except NotReady:
            return  # the rest of the pair is on its way
        except (ValueError, RuntimeError) as exc:
            stamp = self.session.status.observation_stamp_ns
            self.get_logger().error(f"no action for observation {stamp}: {exc}",
                                    throttle_duration_sec=5.0)
            return
        self.action_publisher.publish(action_to_msg(c.action, c.observation_stamp_ns))
        markers.publish_markers(self.marker_publisher, self.session, c, self.session.refuse)
        self.get_logger().debug(f"action for observation {c.observation_stamp_ns}: "
                                f"{np.round(c.action, 3).tolist()} {c.decision}")


def main(args=None) -> int:
    """``ros2 run ha_planner planner --ros-args -p mode:=auto``."""
    return run_node(PlannerNode, "planner", args)


if __name__ == "__main__":
    sys.exit(main())
