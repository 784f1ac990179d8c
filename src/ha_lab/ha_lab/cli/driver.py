"""The stack runner's driver node (:mod:`.stack`): it resets tasks, watches the episode status and
the planner's refusals, and records observation | goal frames.

A refusal of the planner (``ha_msgs_py.refusals``, on ``/diagnostics``) before the first episode
has ended ends the wait at once with one line naming it: in a stack the runner configured itself,
slot states that do not fit the planner's graph (the wrong image size for it, say) are a
misconfiguration that no wait mends. Once an episode has ended, the stack worked as configured,
and a refusal is what a reconfiguration does while the nodes follow it (a sim bridge's new env
reaches perception before the planner, whose graph refuses the new weights' slot states until
it follows too; issue 40): it is logged, and the wait goes on, bounded by the episode timeout,
whose line then names the newest refusal.
"""
from __future__ import annotations

import json

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import EpisodeStatus, msg_to_image, msg_to_status, stamp_ns
from ha_msgs_py.errors import CodecError, OperationError
from ha_msgs_py.refusals import msg_to_refusals

__all__ = ["EpisodeDriver"]


class EpisodeDriver(Node):
    """Resets tasks and watches the episode status and the planner's refusals (module doc);
    records observation | goal frames."""

    def __init__(self, alive=None, record: bool = False, **kwargs) -> None:
        super().__init__("ha_stack_driver", **kwargs)
        self._alive = alive  # raises when a node process has died
        self.record = record
        self.status: EpisodeStatus | None = None
        #: the newest status of the episode :meth:`run_episode` watches, and the episode that
        #: replaced it before it ended (an external goal adopted, another client's reset)
        self.watched: EpisodeStatus | None = None
        self.superseded_by: int | None = None
        self._watch = -1
        self.refusals: list[str] = []  #: the planner's, in order
        self.episodes_ended = 0  #: episodes :meth:`run_episode` saw end (not replaced)
        self._logged = 0  # refusals logged so far (after the first episode)
        self.frames: list[np.ndarray] = []
        self._goals: dict[int, np.ndarray] = {}
        self._last_frame = -1
        self._reset = self.create_client(Trigger, topics.RESET_SERVICE)
        self._select = self.create_client(Trigger, topics.SELECT_ACTION_SERVICE)
        self.create_subscription(DiagnosticArray, topics.EPISODE_STATUS, self._on_status,
                                 qos.LATCHED)
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                 lambda m: self.refusals.extend(msg_to_refusals(m)), qos.DEFAULT)
        if record:
            self.create_subscription(Image, topics.CAMERA_IMAGE, self._on_camera, qos.CAMERA)
            self.create_subscription(Image, topics.GOAL_IMAGE, self._on_goal, qos.LATCHED)

    def _on_status(self, msg) -> None:
        try:
            self.status = msg_to_status(msg)
            if self.status.episode == self._watch:
                self.watched = self.status
        except CodecError as exc:
            self.get_logger().error(f"bad episode status: {exc}")

    def _on_goal(self, msg) -> None:
        self._goals[stamp_ns(msg)] = msg_to_image(msg)

    def _on_camera(self, msg) -> None:
        s, stamp = self.status, stamp_ns(msg)
        if s is None or stamp == self._last_frame or s.goal_stamp_ns not in self._goals:
            return
        from ha_sim_bridge.episode import side_by_side

        self._last_frame = stamp
        self.frames.append(side_by_side({"image": msg_to_image(msg),
                                         "goal": self._goals[s.goal_stamp_ns]}))

    def check(self) -> None:
        """OperationError for a dead node process or, before an episode has ended, the planner's
        first refusal (later ones are logged: module doc)."""
        if self._alive is not None:
            self._alive()
        if self.refusals and not self.episodes_ended:
            raise OperationError(f"planner: {self.refusals[0]}")
        for reason in self.refusals[self._logged:]:
            self.get_logger().warning(f"planner: {reason}")
        self._logged = len(self.refusals)

    def spin_until(self, executor, predicate, timeout: float, what: str) -> None:
        """Spin until ``predicate()``; OperationError on timeout, a dead node process or a refusal
        of the planner (:meth:`check`)."""
        future = Future()

        def check() -> None:
            try:
                self.check()
                if not future.done() and predicate():
                    future.set_result(True)
            except RuntimeError as exc:
                if not future.done():
                    future.set_exception(exc)

        timer = self.create_timer(0.01, check)
        try:
            executor.spin_until_future_complete(future, timeout_sec=timeout)
        except ExternalShutdownException:
            raise KeyboardInterrupt from None
        finally:
            self.destroy_timer(timer)
        if not self.context.ok():
            raise KeyboardInterrupt
        if not future.done():
            newest = (f" (the planner's newest refusal: {self.refusals[-1]})" if self.refusals
                      else "")
            raise OperationError(f"timed out after {timeout:.0f} s waiting for {what}{newest}")
        future.result()

    def wait_ready(self, executor, timeout: float, perception: bool) -> None:
        """The sim bridge's reset, the planner's service and refusals, and (dslate) perception's
        subscription."""
        def ready() -> bool:
            up = (self._reset.service_is_ready() and self._select.service_is_ready()
                  and self.count_publishers(topics.DIAGNOSTICS) >= 2)  # sim bridge and planner
            return up and (not perception
                           or self.count_subscribers(topics.CAMERA_IMAGE) >= 1 + self.record)

        self.spin_until(executor, ready, timeout, "the stack's nodes to start")

    def run_episode(self, executor, timeout: float) -> EpisodeStatus | None:
        """Reset a task and spin until its episode ends; returns the final status.

        An episode that a newer one replaces before it ends (the sim bridge adopted an external
        goal, someone else reset) is over too: its last status comes back, with the newer
        episode in :attr:`superseded_by`, instead of a wait until ``timeout``; None where it was
        replaced before any status of its own came (a goal stream: nothing of it to score)."""
        self.watched, self.superseded_by, self._watch = None, None, -1
        future = self._reset.call_async(Trigger.Request())
        self.spin_until(executor, future.done, timeout, "the reset service")
        answer = future.result()
        if not answer.success:
            raise OperationError(f"reset failed: {answer.message}")
        episode = self._watch = int(json.loads(answer.message)["episode"])
        if self.status is not None and self.status.episode == episode:
            self.watched = self.status  # it came before the service's answer

        def over() -> bool:
            s = self.status
            return s is not None and (s.episode > episode or s.episode == episode and s.done)

        self.spin_until(executor, over, timeout,
                        f"episode {episode} to end (last status {self.status})")
        if self.status.episode != episode:
            self.superseded_by = self.status.episode
            return self.watched
        self.episodes_ended += 1
        return self.status
