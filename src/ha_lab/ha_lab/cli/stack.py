"""The whole HA stack over ROS 2: sim bridge -> perception -> planner, run for whole episodes.

By default each node is its own process (``launch.NodeGroup``: one process group, clean stop on
SIGINT/SIGTERM, no orphans); ``in_process=True`` builds all nodes in this process on one executor.
A small driver node then, per episode, calls the sim bridge's reset service and spins until the
(latched) episode status says the episode is over; the planner runs in ``auto`` mode, so it acts
on every new observation by itself. With ``entities="oracle"`` the sim bridge publishes ground
truth slot states and no perception node runs.
"""
from __future__ import annotations

import json
import signal
import threading
from pathlib import Path

import numpy as np
import rclpy
import rclpy.logging
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.logging import LoggingSeverity
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import EpisodeStatus, msg_to_image, msg_to_status, stamp_ns
from ha_msgs_py.errors import CodecError, OperationError

from .launch import NodeGroup, NodeSpec
from .stack_config import StackConfig

__all__ = ["EpisodeDriver", "node_parameters", "run_stack"]


def node_parameters(cfg: StackConfig) -> dict[str, dict[str, object]]:
    """ROS parameters of each node of the stack (perception only with dslate entities)."""
    out: dict[str, dict[str, object]] = {
        "sim_bridge": dict(env=cfg.env, objects=cfg.objects, setting=cfg.setting, seed=cfg.seed,
                           image_size=cfg.image_size, horizon_factor=cfg.horizon_factor,
                           entities=cfg.entities,
                           num_slots=cfg.slots if cfg.entities == "oracle" else 0,
                           autostart=False),
        "planner": dict(env=cfg.env, graph=cfg.graph, entities=cfg.entities, mode="auto",
                        seed=cfg.seed, preset=cfg.preset),
    }
    if cfg.entities == "dslate":
        out["perception"] = dict(env=cfg.env, checkpoint=cfg.checkpoint, num_slots=cfg.slots,
                                 image_size=cfg.image_size)
    return out


_MODULES = {"sim_bridge": "ha_sim_bridge.node", "perception": "ha_perception.node",
            "planner": "ha_planner.node"}


def _build_nodes(cfg: StackConfig, context: Context, levels: dict) -> list[Node]:
    """The in-process nodes; their loggers' previous levels go into ``levels`` (restored after)."""
    from ha_planner.node import PlannerNode
    from ha_sim_bridge.node import SimBridgeNode

    classes = {"sim_bridge": SimBridgeNode, "planner": PlannerNode}
    if cfg.entities == "dslate":
        from ha_perception.node import PerceptionNode

        classes["perception"] = PerceptionNode
    for name in classes:  # before the nodes exist, so that their start-up lines obey it too
        levels[name] = rclpy.logging.get_logger_level(name)
        rclpy.logging.set_logger_level(name, LoggingSeverity.INFO if cfg.verbose
                                       else LoggingSeverity.WARN)
    return [classes[name](context=context,
                          parameter_overrides=[Parameter(k, value=v) for k, v in p.items()])
            for name, p in node_parameters(cfg).items()]


class EpisodeDriver(Node):
    """Resets tasks and watches the episode status; records observation | goal frames."""

    def __init__(self, alive=None, record: bool = False, **kwargs) -> None:
        super().__init__("ha_stack_driver", **kwargs)
        self._alive = alive  # raises when a node process has died
        self.record = record
        self.status: EpisodeStatus | None = None
        self.frames: list[np.ndarray] = []
        self._goals: dict[int, np.ndarray] = {}
        self._last_frame = -1
        self._reset = self.create_client(Trigger, topics.RESET_SERVICE)
        self._select = self.create_client(Trigger, topics.SELECT_ACTION_SERVICE)
        self.create_subscription(DiagnosticArray, topics.EPISODE_STATUS, self._on_status,
                                 qos.LATCHED)
        if record:
            self.create_subscription(Image, topics.CAMERA_IMAGE, self._on_camera, qos.CAMERA)
            self.create_subscription(Image, topics.GOAL_IMAGE, self._on_goal, qos.LATCHED)

    def _on_status(self, msg) -> None:
        try:
            self.status = msg_to_status(msg)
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

    def spin_until(self, executor, predicate, timeout: float, what: str) -> None:
        """Spin until ``predicate()``; RuntimeError on timeout or a dead node process."""
        future = Future()

        def check() -> None:
            try:
                if self._alive is not None:
                    self._alive()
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
            raise OperationError(f"timed out after {timeout:.0f} s waiting for {what}")
        future.result()

    def wait_ready(self, executor, timeout: float, perception: bool) -> None:
        """The sim bridge's reset, the planner's service and (dslate) perception's subscription."""
        def ready() -> bool:
            up = self._reset.service_is_ready() and self._select.service_is_ready()
            return up and (not perception
                           or self.count_subscribers(topics.CAMERA_IMAGE) >= 1 + self.record)

        self.spin_until(executor, ready, timeout, "the stack's nodes to start")

    def run_episode(self, executor, timeout: float) -> EpisodeStatus:
        """Reset a task and spin until its episode ends; returns the final status."""
        future = self._reset.call_async(Trigger.Request())
        self.spin_until(executor, future.done, timeout, "the reset service")
        answer = future.result()
        if not answer.success:
            raise OperationError(f"reset failed: {answer.message}")
        episode = int(json.loads(answer.message)["episode"])

        def over() -> bool:
            return self.status is not None and self.status.episode == episode and self.status.done

        self.spin_until(executor, over, timeout,
                        f"episode {episode} to end (last status {self.status})")
        return self.status


#: what the recorder waits to see before the first reset (the rest is latched, or follows them;
#: the planner draws markers only while something subscribes, so their publisher is waited for)
_RECORDER_WAITS = (topics.CAMERA_IMAGE, topics.EPISODE_STATUS, topics.ACTION, topics.MARKERS)


def _recorder(cfg: StackConfig, context: Context, levels: dict):
    """The recorder node of ``cfg.record`` (None without one), as quiet as the in-process nodes."""
    if not cfg.record:
        return None
    from ..recorder import RecorderNode

    levels.setdefault("recorder", rclpy.logging.get_logger_level("recorder"))
    rclpy.logging.set_logger_level("recorder", LoggingSeverity.INFO if cfg.verbose
                                   else LoggingSeverity.WARN)
    return RecorderNode(context=context, parameter_overrides=[Parameter("bag", value=cfg.record)])


def _finish_episode(driver, executor, recorder, status: EpisodeStatus, report) -> None:
    """Before the next reset: the final status, the slot states of the final observation (which
    perception may still be encoding) and, where the planner draws, the markers of its last
    action (published after it, on their own topic) are in the bag; a line says so if they never
    come."""
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import MarkerArray

    def newest(topic, msg_type):
        data = recorder.last.get(recorder.resolve_topic_name(topic))
        return None if data is None else deserialize_message(data, msg_type)

    def drew_last_action() -> bool:
        """The newest markers are those of the newest action (true where none were recorded:
        the planner does not draw)."""
        drawn = newest(topics.MARKERS, MarkerArray)
        if drawn is None:
            return True
        action = newest(topics.ACTION, PoseArray)
        return action is not None and any(stamp_ns(m) == stamp_ns(action)
                                          for m in drawn.markers[1:])

    def recorded() -> bool:
        final, slots = (newest(topics.EPISODE_STATUS, DiagnosticArray),
                        newest(topics.CURRENT_ENTITIES, PointCloud2))
        return (final is not None and msg_to_status(final) == status and slots is not None
                and stamp_ns(slots) == status.observation_stamp_ns and drew_last_action())

    try:
        driver.spin_until(executor, recorded, 10.0,
                          "the final status, slot states and markers")
    except OperationError as exc:
        report(f"bag {recorder.writer.path}: episode {status.episode} ends incomplete ({exc})")


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def run_stack(cfg: StackConfig, report=print, gif: str | None = None) -> list[EpisodeStatus]:
    """Run ``cfg.episodes`` episodes through the stack; report one line per episode (see module
    doc).

    SIGTERM is turned into KeyboardInterrupt while it runs (as SIGINT is), so that either signal
    stops the node processes before this returns.
    """
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt) if main else None
    try:
        return _run(cfg, report, gif)
    finally:
        if main:
            signal.signal(signal.SIGTERM, previous)


def _run(cfg: StackConfig, report, gif: str | None) -> list[EpisodeStatus]:
    group = None
    if not cfg.in_process:
        specs = [NodeSpec(name, _MODULES[name], tuple(p.items()))
                 for name, p in node_parameters(cfg).items()]
        group = NodeGroup(specs, cfg.log_dir)
        group.start()
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes: list[Node] = []
    levels: dict[str, LoggingSeverity] = {}
    try:
        nodes = _build_nodes(cfg, context, levels) if cfg.in_process else []
        driver = EpisodeDriver(alive=group.check_alive if group else None, record=gif is not None,
                               context=context)
        nodes.append(driver)
        recorder = _recorder(cfg, context, levels)
        if recorder is not None:
            nodes.append(recorder)
        for node in nodes:
            executor.add_node(node)
        driver.wait_ready(executor, cfg.startup_timeout, perception=cfg.entities == "dslate")
        if recorder is not None:
            driver.spin_until(executor, lambda: recorder.publishers_seen(_RECORDER_WAITS),
                              cfg.startup_timeout, "the recorder to see the stack's publishers")
        results = []
        for i in range(cfg.episodes):
            status = driver.run_episode(executor, cfg.episode_timeout)
            if recorder is not None:
                _finish_episode(driver, executor, recorder, status, report)
            results.append(status)
            report(f"episode {i + 1}/{cfg.episodes} ({cfg.env}, {cfg.objects} objects, "
                   f"{cfg.entities} entities): "
                   f"fractional success {status.fractional_success:.2f}, {status.step} steps, "
                   f"{'solved' if status.terminated else 'not solved'}")
        if gif is not None and driver.frames:
            from ha_sim_bridge.episode import write_gif

            Path(gif).parent.mkdir(parents=True, exist_ok=True)
            write_gif(gif, driver.frames)
            report(f"GIF (observation | goal) of {len(driver.frames)} frames: {gif}")
        if recorder is not None:
            recorder.close()
            report(f"bag of {sum(recorder.writer.counts.values())} messages: {cfg.record}")
        return results
    finally:
        executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        for name, level in levels.items():  # a library call leaves the process's logging as it was
            rclpy.logging.set_logger_level(name, level)
        if group is not None:
            group.stop()
