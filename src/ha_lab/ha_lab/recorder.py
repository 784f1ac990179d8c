"""``recorder`` node: every topic of a running stack into a rosbag2 bag (MCAP storage).

``ros2 run ha_lab record --ros-args -p bag:=episodes/run1`` records until Ctrl-C, then finishes
the bag (its MCAP summary and metadata.yaml); ``ha demo --record DIR`` (and
``scripts/run_stack.py --record DIR``) run it beside the stack. The topics are
``ha_msgs_py.topics.RECORDED``: every ``ha/`` topic and ``diagnostics``, names relative, so a
``__ns:=`` remap records that namespace's stack. Each is subscribed with the reliability and
durability its publishers offer (latched topics give their last sample at once, the camera is
best effort as published) and a history of at least :data:`QUEUE` messages, so that a burst
waits in the queue instead of replacing what the recorder has not taken yet. Subscriptions are
raw: the bag holds the CDR bytes as they came off the wire, nothing is deserialized (see
:mod:`ha_lab.bag`). A message's bag time is its receive time, its publish time the publisher's
source stamp.

Chunks go to disk as they close, at the latest :data:`ha_lab.bag.CHUNK_AGE_S` s after their
first message (a timer checks), so a crash loses about a second of recording at most. A failed
write (a full disk) is logged once, naming the file, and recording stops there (``failure``
says why; what was written stays readable); a bag path that cannot be made (read-only, a
symlink loop, a name too long) ends the node with one line.

Started as its own process (``ros2 run``), the recorder first lowers its own scheduling priority
by ``nice`` (default 10): on a machine whose cores the stack keeps busy it then takes the CPU
between the loop's steps instead of from them (benchmarks/results/design-choices.md), and the
messages wait in its subscriptions' queues meanwhile.
"""
from __future__ import annotations

import functools
import importlib
import os
import sys
import time
from dataclasses import dataclass

import rclpy.logging
from rclpy.node import Node
from rclpy.qos import QoSProfile

from ha_msgs_py import qos, topics
from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import check_fields, described, ros_params
from ha_msgs_py.node_main import destroyed_if_init_fails, run_node
from ha_msgs_py.params import declare_all

from .bag import CHUNK_AGE_S, BagWriter

__all__ = ["QUEUE", "RecorderConfig", "RecorderNode", "main", "message_class",
           "recorder_process", "subscribe_recorded"]

#: the least history depth of the recorder's subscriptions
QUEUE = 100


@dataclass(frozen=True)
class RecorderConfig:
    """Parameters of the recorder node."""

    bag: str = described("", "bag directory to create; empty: ha-<date>-<time> here")
    nice: int = described(10, "niceness the recorder adds to its own process when started as "
                              "one (ros2 run ha_lab record); 0: none", range=(0, 19))

    def __post_init__(self) -> None:
        check_fields(self)


PARAMS = ros_params(RecorderConfig)


def message_class(type_name: str):
    """``sensor_msgs/msg/Image`` -> the rclpy message class."""
    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def subscribe_recorded(node: Node, on_message) -> list[tuple[str, topics.Interface]]:
    """Raw subscriptions of ``node`` to every recorded topic (``topics.RECORDED``, relative names
    resolved in its namespace), each with the reliability and durability its publishers offer
    and a history of at least :data:`QUEUE`: ``on_message(resolved name, CDR bytes, message
    info)``. Returns the (resolved name, interface) pairs (the recorder's and ``ha view``'s)."""
    recorded = [(node.resolve_topic_name(i.name), i) for i in topics.RECORDED]
    for name, i in recorded:
        offered = qos.qos_for(i.name)
        node.create_subscription(
            message_class(i.type), i.name, functools.partial(on_message, name),
            QoSProfile(history=offered.history, depth=max(offered.depth, QUEUE),
                       reliability=offered.reliability, durability=offered.durability),
            raw=True)
    return recorded


@destroyed_if_init_fails
class RecorderNode(Node):
    """The recorder (module docstring). ``**kwargs`` go to Node (e.g. ``context=``);
    ``own_process``: the node is its process's only one, so ``nice`` applies (never to a stack
    that runs the recorder in its own process, such as ``ha demo --record``)."""

    def __init__(self, own_process: bool = False, **kwargs) -> None:
        super().__init__("recorder", **kwargs)
        declare_all(self, PARAMS)
        self.niceness = os.nice(int(self.get_parameter("nice").value)) if own_process else None
        path = self.get_parameter("bag").value or time.strftime("ha-%Y%m%d-%H%M%S")
        recorded = [(self.resolve_topic_name(i.name), i) for i in topics.RECORDED]
        self.writer = BagWriter(path, [(name, i.type, qos.qos_for(i.name))
                                       for name, i in recorded])
        #: the newest CDR bytes per recorded topic (resolved name)
        self.last: dict[str, bytes] = {}
        #: why recording stopped before close (a failed write), else None
        self.failure: str | None = None
        subscribe_recorded(self, self._on_message)
        self.create_timer(CHUNK_AGE_S / 2, self._flush_due)
        self.get_logger().info(f"recording {len(recorded)} topics into {self.writer.path}")

    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        if self.writer.closed:
            return
        try:
            self.writer.write(topic, data, time.time_ns(), info.get("source_timestamp") or None)
        except OSError as exc:
            self._stop(exc)
            return
        self.last[topic] = data

    def _flush_due(self) -> None:
        try:
            self.writer.flush_due()
        except OSError as exc:
            self._stop(exc)

    def _stop(self, exc: OSError) -> None:
        """A failed write: said once, and nothing more is recorded."""
        self.failure = (f"recording stopped: {exc.strerror} writing {exc.filename}; the bag "
                        f"holds the {self.writer.saved} messages written before")
        self._failure_told = False
        self.get_logger().error(self.failure)

    def take_failure(self) -> str | None:
        """:attr:`failure` the first time it is asked for (for the owner to say once)."""
        if self.failure is None or self._failure_told:
            return None
        self._failure_told = True
        return self.failure

    def publishers_seen(self, names) -> bool:
        """Whether every topic of ``names`` (relative, as in ha_msgs_py.topics) has a publisher
        in this node's view of the graph (so that its subscription has matched it)."""
        return all(self.count_publishers(name) > 0 for name in names)

    def close(self) -> None:
        """Finish the bag (summary, metadata.yaml); later messages are not recorded."""
        if not self.writer.closed:
            try:
                self.writer.close()
            except OSError as exc:
                self._stop(exc)
                return
            # after a Ctrl-C the context is down, and a node logger's /rosout copy would fail
            # with a line of its own: the console alone says it then
            logger = self.get_logger() if self.context.ok() else rclpy.logging.get_logger(
                f"{self.get_name()}.bag")
            logger.info(f"bag {self.writer.path}: {sum(self.writer.counts.values())} messages")

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def recorder_process() -> RecorderNode:
    """The recorder as its process's only node (``nice`` applies); a bag it cannot create (a
    full disk too) is one line (a UsageError, which ``run_node`` reports)."""
    try:
        return RecorderNode(own_process=True)
    except OSError as exc:
        raise UsageError(f"bag: {exc.strerror}: {exc.filename}") from None


def main(args=None) -> int:
    """``ros2 run ha_lab record --ros-args -p bag:=DIR``."""
    return run_node(recorder_process, "recorder", args, config=RecorderConfig, executable="record")


if __name__ == "__main__":
    sys.exit(main())
