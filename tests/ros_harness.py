"""In-process ROS test harness: one Context per test, waits by spinning until a future resolves.

Usage (as a fixture)::

    with RosHarness() as ros:
        sim = ros.add(SimBridgeNode(context=ros.context))
        images = ros.listen(Image, topics.CAMERA_IMAGE, qos.CAMERA)
        ros.wait_for(lambda: images.msgs, timeout=10)

Nothing here sleeps a fixed time: ``wait_for`` checks its predicate from a 5 ms timer and
resolves a Future that ``spin_until_future_complete`` waits on, with a timeout.
"""
from __future__ import annotations

import itertools
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future

_names = itertools.count()


class Listener:
    """Every message received on one topic, in order."""

    def __init__(self, node: Node, msg_type, topic: str, qos_profile) -> None:
        self.msgs: list = []
        self.sub = node.create_subscription(msg_type, topic, self.msgs.append, qos_profile)


class Rosout:
    """The log lines of the nodes under test (every rclpy node publishes them on /rosout).

    Transient local, as rcl's /rosout publishers are: lines logged before the subscription matched
    (a loaded machine discovers slowly) still arrive.
    """

    def __init__(self, ros: "RosHarness") -> None:
        from rcl_interfaces.msg import Log
        from rclpy.qos import DurabilityPolicy, QoSProfile

        profile = QoSProfile(depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.lines = ros.listen(Log, "/rosout", profile).msgs

    def count(self, text: str, node: str | None = None) -> int:
        """Lines holding ``text`` (of the node named ``node`` only, when given)."""
        return sum(text in m.msg and node in (None, m.name) for m in self.lines)


class RosHarness:
    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.probe = self.add(Node(f"probe_{next(_names)}", context=self.context))
        self.nodes: list[Node] = [self.probe]

    def __enter__(self) -> "RosHarness":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add(self, node: Node) -> Node:
        self.executor.add_node(node)
        if hasattr(self, "nodes"):
            self.nodes.append(node)
        return node

    def remove(self, node: Node) -> None:
        """Stop and destroy one node (e.g. to restart it)."""
        self.executor.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    def listen(self, msg_type, topic: str, qos_profile) -> Listener:
        return Listener(self.probe, msg_type, topic, qos_profile)

    def wait_for(self, predicate, timeout: float = 10.0, what: str = "condition") -> None:
        """Spin until ``predicate()`` is truthy; AssertionError after ``timeout`` seconds."""
        future = Future()

        def check() -> None:
            if not future.done() and predicate():
                future.set_result(True)

        timer = self.probe.create_timer(0.005, check)
        try:
            check()
            if not future.done():
                self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        finally:
            self.probe.destroy_timer(timer)
        assert future.done(), f"timed out after {timeout} s waiting for {what}"

    def call(self, srv_type, name: str, request=None, timeout: float = 10.0):
        """Call a service and return its response."""
        client = self.probe.create_client(srv_type, name)
        try:
            assert client.wait_for_service(timeout_sec=timeout), f"service {name} not available"
            future = client.call_async(request if request is not None else srv_type.Request())
            self.executor.spin_until_future_complete(future, timeout_sec=timeout)
            assert future.done(), f"service {name} did not answer within {timeout} s"
            return future.result()
        finally:
            self.probe.destroy_client(client)

    def call_until(self, srv_type, name: str, ok, timeout: float = 10.0):
        """Call a service again and again (spinning in between) until ``ok(response)``; return
        it."""
        deadline = time.monotonic() + timeout
        while True:
            response = self.call(srv_type, name, timeout=timeout)
            if ok(response):
                return response
            assert (time.monotonic()
                    < deadline), f"{name} never answered as wanted; last: {response}"
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.executor.shutdown()
        for node in reversed(self.nodes):
            node.destroy_node()
        self.nodes.clear()
        rclpy.shutdown(context=self.context)


def sigint_default() -> None:
    """``preexec_fn`` of a child process a test stops with SIGINT: SIGINT's default disposition,
    whatever this process has (``nohup`` and some CI runners start the tests with SIGINT ignored,
    which every child inherits, and such a child would not stop)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def flat_image(value: int, stamp: int, size: int = 64):
    """A sensor_msgs/Image of one grey ``value`` everywhere, stamped ``stamp`` (ns)."""
    import numpy as np

    from ha_msgs_py.codecs import image_to_msg

    return image_to_msg(np.full((size, size, 3), value, np.uint8), stamp)


def perception_node(ros: RosHarness, checkpoint, **params):
    """A perception node on ``checkpoint`` with ``params``, and the probe's ends of its topics:
    (node, camera publisher, goal publisher, current slot states, goal slot states), matched both
    ways (the probe's images reach the node, its slot states the listeners: a listener matched
    late would get only the newest latched message)."""
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Image, PointCloud2

    from ha_msgs_py import qos, topics
    from ha_perception.node import PerceptionNode

    overrides = ([Parameter("checkpoint", value=str(checkpoint))]
                 + [Parameter(k, value=v) for k, v in params.items()])
    node = ros.add(PerceptionNode(context=ros.context, parameter_overrides=overrides))
    cam = ros.probe.create_publisher(Image, topics.CAMERA_IMAGE, qos.CAMERA)
    goal = ros.probe.create_publisher(Image, topics.GOAL_IMAGE, qos.LATCHED)
    current = ros.listen(PointCloud2, topics.CURRENT_ENTITIES, qos.LATCHED)
    goals = ros.listen(PointCloud2, topics.GOAL_ENTITIES, qos.LATCHED)
    ros.wait_for(lambda: cam.get_subscription_count() and goal.get_subscription_count()
                 and node.count_subscribers(topics.CURRENT_ENTITIES)
                 and node.count_subscribers(topics.GOAL_ENTITIES), what="matching")
    return node, cam, goal, current, goals
