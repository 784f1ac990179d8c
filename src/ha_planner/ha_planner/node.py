"""``planner`` node: newest (current, goal) slot states -> a pick-and-place action (Alg. 2 l.5-14).

Slot states and the episode status arrive latched (a restarted planner picks up at once).
``ha/select_action`` (std_srvs/Trigger) answers with the action for the newest pair as JSON
(``codecs.action_to_json``) or says why there is none; ``mode:=auto`` publishes one per new
observation, with markers (:mod:`~.markers`). Rules: :class:`~.session.PlannerSession`;
parameters: :class:`~.node_params.PlannerConfig` (``--help``); a change is proved before it is
accepted (``entities:=oracle`` on a dSLATE stack is refused, and so is an ``env`` the sim bridge
does not run), else the old configuration goes on. A status of another env sets ``env`` (the
shipped graph of that env, or the ``graph`` set, which must suit it) and drops the slot states of
the env before; where that fails, the planner refuses in one line and plans on nothing.
Each refusal is logged once and published on ``/diagnostics`` (``ha_msgs_py.refusals``).
"""
from __future__ import annotations

import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ha_msgs_py import codecs, qos, topics
from ha_msgs_py.entities_info import msg_to_entities_info
from ha_msgs_py.errors import CodecError, UsageError
from ha_msgs_py.node_main import destroyed_if_init_fails, run_node
from ha_msgs_py.params import declare_all, on_set_parameters
from ha_msgs_py.refusals import refusal_to_msg

from .control import ControlConfig, HAPolicy
from .graph_files import load_graph
from .markers import publish_markers
from .node_params import PARAMS, PlannerConfig
from .session import NotReady, PlannerSession, graph_misfit
from .shipped import default_graph_dir

__all__ = ["PlannerNode", "main"]


@destroyed_if_init_fails
class PlannerNode(Node):
    """Alg. 2 as a ROS node (module docstring). ``**kwargs`` go to Node (e.g. ``context=``)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("planner", **kwargs)
        declare_all(self, PARAMS)
        # one-shot timer: check the pair again and act, once new parameters are stored
        self._kick = None
        self._check(self._values())  # bad mode / entities / control choices: refuse to start
        # its refusals, for diagnostic tools and the stack runner (ha_msgs_py.refusals)
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                                           qos.DEFAULT)
        #: the slot states, status, checks and retry budget (ha_planner.session)
        self.session = PlannerSession(self.get_parameter("entities").value, refuse=self._refused)
        try:
            self.session.policy = self._load(self._values())
        except (OSError, ValueError) as exc:
            self.get_logger().error(f"no transition graph: {exc}; set the `graph` parameter to a "
                                    f"good one")
        self.action_publisher = self.create_publisher(PoseArray, topics.ACTION, qos.ACTION)
        # what it sees and does (markers.py); latched: a late viewer gets the last
        self.marker_publisher = self.create_publisher(MarkerArray, topics.MARKERS, qos.LATCHED)
        self._drawing_failures: set[str] = set()  # why markers could not be drawn, logged once
        self._sim_env: str | None = None  # the env of the sim bridge's episode status
        self._unfollowed: str | None = None  # why it cannot plan on that env (None: it can)
        # the status and the info first: an executor runs ready callbacks in that order, and
        # slot states are judged by the newest of both
        self.create_subscription(DiagnosticArray, topics.EPISODE_STATUS, self.on_status,
                                 qos.LATCHED)
        self.create_subscription(String, topics.ENTITIES_INFO, self.on_info, qos.LATCHED)
        for which, topic in (("current", topics.CURRENT_ENTITIES), ("goal", topics.GOAL_ENTITIES)):
            self.create_subscription(PointCloud2, topic,
                                     lambda m, w=which: self.on_entities(w, m), qos.LATCHED)
        self.create_service(Trigger, topics.SELECT_ACTION_SERVICE, self.on_select)
        on_set_parameters(self, PARAMS, self._apply_parameters)

    def _refused(self, reason: str) -> None:
        """A refusal of input (the session's, once per reason): logged and on /diagnostics."""
        self.get_logger().error(reason)
        stamp = self.get_clock().now().nanoseconds
        self.diagnostics_publisher.publish(refusal_to_msg(reason, stamp))

    def _not_drawn(self, reason: str) -> None:
        """Why the markers failed, logged once per reason; no refusal: the action stands, and a
        stack runner that stops on refusals goes on."""
        if reason not in self._drawing_failures:
            self._drawing_failures.add(reason)
            self.get_logger().error(reason)

    @property
    def rechecking(self) -> bool:
        """Whether a parameter change's re-check of the pair is still to run."""
        return self._kick is not None

    # ---- graph and parameters ------------------------------------------------------------------
    def _values(self, changes: dict | None = None) -> dict:
        return {name: self.get_parameter(name).value for name in PARAMS} | dict(changes or {})

    @staticmethod
    def _check(p: dict) -> ControlConfig:
        PlannerConfig(**p)  # each value inside its declared choices and range (one-line refusal)
        choices = {k: p[k] or None for k in ("sample", "edge_action", "fallback")}  # "": preset's
        return ControlConfig.for_env(p["env"], p["preset"], p["entities"], **choices)

    def _load(self, p: dict) -> HAPolicy:
        config = self._check(p)
        path = p["graph"] or default_graph_dir(p["env"], p["entities"])
        graph = load_graph(path, p["env"])
        if wrong := graph_misfit(graph, p["entities"]):
            raise UsageError(f"graph {path} {wrong}")
        rng = np.random.default_rng(p["seed"])
        policy = HAPolicy(graph, config,
                          random_action=lambda: graph.edge_action[rng.integers(graph.num_edges)],
                          seed=p["seed"])
        self.get_logger().info(f"graph {path}: {graph.num_nodes} nodes, {graph.num_edges} edges")
        return policy

    def _apply_parameters(self, changes: dict) -> None:
        """Prove ``changes`` (a new graph or policy loads and fits the slot states) and take them;
        raise to refuse them (``ha_msgs_py.params.on_set_parameters``)."""
        values = self._values(changes)
        self._check(values)
        if "env" in changes and self._sim_env not in (None, values["env"]):
            raise UsageError(f"env {values['env']} refused: the sim bridge runs {self._sim_env} "
                             f"(its episode status), and this node follows it; set the sim "
                             f"bridge's env instead")
        if set(changes) - {"mode", "max_retries", "avoid_no_ops"}:  # a new graph or policy
            policy = self._load(values)
            if wrong := self.session.misfit(policy.graph, values["entities"]):
                raise UsageError(f"{wrong}; nothing changed")
            self.session.policy = policy
        self.session.source = values["entities"]
        if self._kick is None:
            # the new values are stored after this callback returns: a new graph or source checks
            # the slot states again, and `mode:=auto` acts at once, from a one-shot timer
            self._kick = self.create_timer(0.001, self._after_parameters)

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
            stamp, entities = codecs.stamp_ns(msg), codecs.msg_to_entities(msg)
        except CodecError as exc:
            self.session.refuse(f"{which} slot states refused: {exc}")
            return
        if self.session.on_entities(which, stamp, entities):
            self._maybe_act()

    def on_status(self, msg: DiagnosticArray) -> None:
        try:
            status, stamp = codecs.msg_to_status(msg), codecs.stamp_ns(msg)
        except CodecError as exc:
            self.get_logger().error(f"episode status dropped: {exc}")
            return
        if status.episode >= 0:
            self._follow(status.env)
        self.session.on_status(status, stamp)
        self._maybe_act()

    def _follow(self, env: str) -> None:
        """Plan on the sim bridge's ``env``: the ``env`` parameter set as a user would (the shipped
        graph of that env, or the ``graph`` set, which must suit it); the slot states of the env
        before are dropped. Where the planner cannot, it refuses in one line and plans on
        nothing of that env."""
        self._sim_env, self._unfollowed = env, None
        if env == self.get_parameter("env").value:
            return
        self.session.forget()
        result = self.set_parameters([Parameter("env", value=env)])[0]
        if result.successful:
            self.get_logger().info(f"planner follows the sim bridge to env {env}")
        else:
            self._unfollowed = f"cannot follow the sim bridge to env {env}: {result.reason}"
            self.session.refuse(self._unfollowed)

    # ---- Alg. 2 --------------------------------------------------------------------------------
    def on_select(self, request, response):
        if self._unfollowed is not None:
            response.message, response.success = self._unfollowed, False
            return response
        try:
            c = self.session.select()
            response.message = codecs.action_to_json(c.action, c.observation_stamp_ns,
                                                     c.goal_stamp_ns, **c.decision)
            response.success = True
        except (ValueError, RuntimeError) as exc:  # NotReady and CodecError are ValueErrors
            response.message, response.success = str(exc), False
        return response

    def _maybe_act(self) -> None:
        p = self._values()
        if (p["mode"] != "auto" or self._unfollowed is not None
                or not self.session.should_act(p["max_retries"])):
            return
        try:
            c = self.session.act(p["max_retries"], p["avoid_no_ops"])
        except NotReady:
            return  # the rest of the pair is on its way
        except (ValueError, RuntimeError) as exc:
            stamp = self.session.status.observation_stamp_ns
            self.get_logger().error(f"no action for observation {stamp}: {exc}",
                                    throttle_duration_sec=5.0)
            return
        self.action_publisher.publish(codecs.action_to_msg(c.action, c.observation_stamp_ns))
        publish_markers(self.marker_publisher, self.session, c, self._not_drawn)
        self.get_logger().debug(f"action for observation {c.observation_stamp_ns}: "
                                f"{np.round(c.action, 3).tolist()} {c.decision}")


def main(args=None) -> int:
    """``ros2 run ha_planner planner --ros-args -p mode:=auto``."""
    return run_node(PlannerNode, "planner", args, PlannerConfig)


if __name__ == "__main__":
    sys.exit(main())
