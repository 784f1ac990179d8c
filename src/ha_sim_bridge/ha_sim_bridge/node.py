"""``sim_bridge`` node: one of HA's envs behind HA's topics (names in ha_msgs_py.topics).

Publishes the camera image o_t (on reset, after every executed action, and again every
``republish_period`` s with the same stamp), the goal image o_g (latched) and the episode status
(latched; the same message goes to ``/diagnostics`` for diagnostic tools). The status says the
task's env, object count and image size, which perception and the planner follow; on reset it
goes out before the task's images, so that they follow before those come. Executes pick-and-place
actions from the action topic; a malformed, stale or off-workspace action is refused with a logged
reason (see ``session.SimSession.check``). The ``ha/reset`` service (std_srvs/Trigger) starts a new
task. A goal image that someone else publishes on the goal topic, with any QoS (``ros2 topic pub``
too: ``qos.GOAL_IN``), drives a new episode on the current scene (``SimSession.adopt_goal``): a
zero, stale or future stamp is replaced by the time of receipt, and the goal is re-published
latched, so perception and late joiners get it. The bridge's own goals, which its subscription
receives too, are told apart by writer (``own_writes.OwnWrites``) and never adopted, so a goal
storm of any rate ends with its last goal adopted. Repeated log lines (adopted or refused goals,
rejected actions) are throttled to one a second. With ``autostart:=false`` a latched status with
episode -1 says that no episode runs yet.

With ``entities:=oracle`` this node also publishes ground-truth slot states
(``oracle.current_entities`` / ``goal_entities``) on the slot-state topics, stamped like the
images, and latches ``EntitiesInfo(source="oracle", ...)`` on the entities-info topic; the
perception node is not started: perception only sees pixels, the ground truth lives here. With the
default ``entities:=dslate`` the perception node makes the slot states, and this node does not
advertise those topics (its publishers exist only while the running config is oracle), and
``entities:=oracle`` is refused while another node publishes slot states.
Parameters are those of :class:`node_params.SimBridgeConfig` (``ros2 param describe /sim_bridge
<name>``); changes are validated, the env a new world needs is built before the change is
accepted (so a count the env refuses is refused with its reason, and the running config goes
on), and they take effect at the next reset (``republish_period`` at once). A new camera
subscriber gets the newest image as soon as it matches, not only at the next re-publication.
"""
from __future__ import annotations

import json
import sys
from dataclasses import fields, replace

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import (
    NO_EPISODE,
    EpisodeStatus,
    entities_to_msg,
    image_to_msg,
    msg_to_action,
    msg_to_image,
    stamp_ns,
    status_to_msg,
    time_msg,
)
from ha_msgs_py.entities_info import EntitiesInfo, entities_info_to_msg
from ha_msgs_py.errors import CodecError
from ha_msgs_py.node_main import destroyed_if_init_fails, run_node
from ha_msgs_py.params import declare_all, on_set_parameters

from .node_params import PARAMS, SimBridgeConfig
from .oracle import current_entities, goal_entities
from .own_writes import OwnWrites
from .session import ActionRejected, SimSession

__all__ = ["SimBridgeNode", "PARAMS", "main"]


@destroyed_if_init_fails
class SimBridgeNode(Node):
    """The env as a ROS node (module docstring). ``**kwargs`` go to Node (e.g. ``context=``)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("sim_bridge", **kwargs)
        declare_all(self, PARAMS)
        self.config = SimBridgeConfig(**{f.name: self.get_parameter(f.name).value
                                          for f in fields(SimBridgeConfig)})
        self._session = SimSession(self.config)
        self._last_stamp = 0
        self._camera_msg: Image | None = None
        self._pub_camera = self.create_publisher(
            Image, topics.CAMERA_IMAGE, qos.CAMERA,
            event_callbacks=PublisherEventCallbacks(matched=self._on_camera_matched))
        # every goal written through it is recorded: the goal subscription below receives them
        # too, and must tell them from goals of others (own_writes.OwnWrites)
        self._pub_goal = OwnWrites(self.create_publisher(Image, topics.GOAL_IMAGE, qos.LATCHED))
        #: (current, goal slot states, entities info) publishers while the config is oracle:
        #: with dslate perception publishes those topics, and only it advertises them
        self.oracle_publishers: tuple | None = None
        self._pub_status = self.create_publisher(DiagnosticArray, topics.EPISODE_STATUS,
                                                 qos.LATCHED)
        # the same status for diagnostic tools (rqt_robot_monitor, Foxglove's diagnostics panel)
        self._pub_diagnostics = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                                      qos.DEFAULT)
        self.create_subscription(PoseArray, topics.ACTION, self._on_action, qos.ACTION)
        # goals from any publisher: volatile matches `ros2 topic pub` and latched publishers alike
        self.create_subscription(Image, topics.GOAL_IMAGE, self._on_goal, qos.GOAL_IN)
        self.create_service(Trigger, topics.RESET_SERVICE, self._on_reset)
        self.republish_timer = None
        self._set_republish(self.config.republish_period)
        on_set_parameters(self, PARAMS, self._apply_parameters,
                          refused=(TypeError, ValueError, RuntimeError, OSError))
        if self.config.autostart:
            self.reset_task()
        else:  # latched: a planner holding an older sim's episode learns that none runs now
            self._pub_status.publish(status_to_msg(EpisodeStatus(
                self.config.env, -1, 0, 0, "task", 0, 0, NO_EPISODE, False, False),
                self._new_stamp()))

    @property
    def session(self) -> SimSession:
        """The episode bookkeeping (read it; drive it through the topics and services)."""
        return self._session

    # ---- parameters ----------------------------------------------------------------------------
    def _apply_parameters(self, changes: dict) -> None:
        """Take ``changes`` for the next reset; raise to refuse them
        (``ha_msgs_py.params.on_set_parameters``)."""
        new = replace(self.config, **changes)
        if new.entities == "oracle" and self.config.entities != "oracle":
            self._check_no_other_source()
        # a new world's env is built now: one it refuses is refused here, the old one runs on
        self._session.reconfigure(new)
        if new.republish_period != self.config.republish_period:
            self._set_republish(new.republish_period)
        self.config = new
        self.get_logger().info(f"parameters accepted; they take effect at the next reset: {new}")

    def _check_no_other_source(self) -> None:
        """ValueError while another node publishes slot states (perception: a dSLATE stack), which
        oracle ones would contend with on the same topics."""
        me = (self.get_name(), self.get_namespace())
        others = sorted({i.node_name for i in self.get_publishers_info_by_topic(
            self.resolve_topic_name(topics.CURRENT_ENTITIES))
            if (i.node_name, i.node_namespace) != me})
        if others:
            raise ValueError(f"entities oracle refused: {', '.join(others)} publishes slot states "
                             f"on {topics.CURRENT_ENTITIES}; stop it first (one source of slot "
                             f"states per stack)")

    def _set_republish(self, period: float) -> None:
        if self.republish_timer is not None:
            self.destroy_timer(self.republish_timer)
            self.republish_timer = None
        if period > 0:
            self.republish_timer = self.create_timer(period, self._republish)

    # ---- episode -------------------------------------------------------------------------------
    def reset_task(self) -> dict:
        """Start a new task and publish goal, observation and status; returns a summary."""
        self._session.reset(self._new_stamp)
        # the status first: it says what the new task's images need (env, objects, image size),
        # and perception and the planner follow it before those images come
        self._publish_status()
        self._publish_goal(image_to_msg(self._session.goal_image, self._session.goal_stamp))
        self._publish_observation(status=False)
        info = self._session.info
        summary = {"episode": self._session.episode, "env": self._session.config.env,
                   "objects": len(info["colors"]), "num_constraints": int(info["num_constraints"]),
                   "horizon": int(info["horizon"]), "goal_stamp_ns": self._session.goal_stamp}
        self.get_logger().info(f"new task: {summary}")
        return summary

    def _on_reset(self, request, response):
        try:
            response.message, response.success = json.dumps(self.reset_task()), True
        except ValueError as exc:
            self.get_logger().error(f"reset failed: {exc}")
            response.message, response.success = str(exc), False
        return response

    def _on_action(self, msg) -> None:
        try:
            action = msg_to_action(msg)
            result = self._session.execute(action, stamp_ns(msg), self._new_stamp)
        except (CodecError, ActionRejected) as exc:
            self.get_logger().warning(f"action rejected: {exc}", throttle_duration_sec=1.0)
            self._session.reject(str(exc))
            self._publish_status()
            return
        self._publish_observation()
        self.get_logger().info(f"step {self._session.status_fields()['step']}: {result}")

    def _on_goal(self, msg: Image, info: dict) -> None:
        if self._pub_goal.is_own(info):
            return  # this node's own goal, the running one or an earlier one (never adopted)
        stamp = stamp_ns(msg)
        if stamp == self._session.goal_stamp:
            return  # a copy of the running goal
        try:
            size = self._session.config.image_side
            image = msg_to_image(msg, expected_size=(size, size))
            if (self._session.goal_source == "external"
                    and np.array_equal(image, self._session.goal_image)):
                return  # the running goal again (`ros2 topic pub` at a rate, a re-sent sample)
            # a zero, stale or future stamp (`ros2 topic pub` without `header: auto`, another
            # clock) is replaced by the time of receipt: perception encodes the adopted stamp
            now = self._new_stamp()
            received = stamp if self._session.goal_stamp < stamp <= now else now
            self._session.adopt_goal(received, self._new_stamp(), image)
        except ValueError as exc:  # CodecError is a ValueError
            self.get_logger().error(f"external goal refused: {exc}", throttle_duration_sec=1.0)
            return
        restamped = f", stamped {received} on receipt" if received != stamp else ""
        # a goal stream logs one line a second; the skipped lines' episodes are the status's
        self.get_logger().info(f"external goal adopted (stamp {stamp}{restamped}): episode "
                               f"{self._session.episode}", throttle_duration_sec=1.0)
        msg.header.stamp = time_msg(received)
        self._publish_goal(msg)  # latched: perception and late joiners get the adopted goal
        self._publish_observation()

    # ---- publishing ----------------------------------------------------------------------------
    def _new_stamp(self) -> int:
        """Strictly increasing stamps, so that every observation has its own."""
        self._last_stamp = max(self.get_clock().now().nanoseconds, self._last_stamp + 1)
        return self._last_stamp

    def _publish_goal(self, msg: Image) -> None:
        self._pub_goal.publish(msg)
        s, pubs = self._session, self._oracle_publishers()
        if pubs is not None and s.goal_source == "task":
            goal = goal_entities(s.info, s.config.slots)
            # latched, and again with every task: a planner that got a bad one recovers at the next
            # reset
            pubs[2].publish(entities_info_to_msg(
                EntitiesInfo("oracle", goal.z.shape[-1], goal.s.shape[-1], goal.attn.shape[-1])))
            pubs[1].publish(entities_to_msg(goal, s.goal_stamp, xy=goal.s[:, :2]))

    def _publish_observation(self, status: bool = True) -> None:
        """The new observation: the camera image first (perception's encode is the longest leg
        of image -> action), then the oracle's slot states and (``status``) the status the planner
        pairs them with. A reset sends its status before all of these (:meth:`reset_task`)."""
        s, pubs = self._session, self._oracle_publishers()
        self._camera_msg = image_to_msg(s.image, s.observation_stamp)
        self._pub_camera.publish(self._camera_msg)
        if pubs is not None:
            current = current_entities(s.info, s.config.slots)  # oracle states start with x-y
            pubs[0].publish(entities_to_msg(current, s.observation_stamp, xy=current.s[:, :2]))
        if status:
            self._publish_status()

    def _oracle_publishers(self) -> tuple | None:
        """:attr:`oracle_publishers`, made or destroyed as the running config's entities say."""
        oracle = self._session.config.entities == "oracle"
        if oracle and self.oracle_publishers is None:
            self.oracle_publishers = tuple(self.create_publisher(kind, topic, qos.LATCHED) for
                                           kind, topic in ((PointCloud2, topics.CURRENT_ENTITIES),
                                                           (PointCloud2, topics.GOAL_ENTITIES),
                                                           (String, topics.ENTITIES_INFO)))
        elif not oracle and self.oracle_publishers is not None:
            for publisher in self.oracle_publishers:
                self.destroy_publisher(publisher)
            self.oracle_publishers = None
        return self.oracle_publishers

    def _publish_status(self) -> None:
        if self._session.episode < 0:
            return  # no task yet (autostart:=false before the first reset)
        msg = status_to_msg(EpisodeStatus(**self._session.status_fields()), self._new_stamp())
        self._pub_status.publish(msg)
        self._pub_diagnostics.publish(msg)

    def _republish(self) -> None:
        if self._camera_msg is not None:
            self._pub_camera.publish(self._camera_msg)

    def _on_camera_matched(self, status) -> None:
        # a new camera subscriber: it need not wait for the timer
        if status.current_count_change > 0:
            self._republish()

    def destroy_node(self) -> None:
        self._session.close()
        super().destroy_node()


def main(args=None) -> int:
    """``ros2 run ha_sim_bridge sim_bridge --ros-args -p objects:=5``."""
    return run_node(SimBridgeNode, "sim_bridge", args, SimBridgeConfig)


if __name__ == "__main__":
    sys.exit(main())
