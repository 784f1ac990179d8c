"""``recorder`` node: every ``ha/`` topic of a running stack into a rosbag2 bag (MCAP storage).

``ros2 run ha_lab record --ros-args -p bag:=episodes/run1`` records until Ctrl-C, then writes the
bag's metadata.yaml; ``ha demo --record DIR`` (and ``scripts/run_stack.py --record DIR``) run it
beside the stack. The topics are ``ha_msgs_py.topics.RECORDED`` (names relative, so a
``__ns:=`` remap records that namespace's stack), each subscribed with the QoS its publishers
offer: latched topics give their last sample at once, the camera is best effort as published.
Subscriptions are raw: the bag holds the CDR bytes as they came off the wire, nothing is
deserialized (see :mod:`ha_lab.bag`). A message's bag time is its receive time.

Started as its own process (``ros2 run``), the recorder first lowers its own scheduling priority
by ``nice`` (default 10): on a machine whose cores the stack keeps busy it then takes the CPU
between the loop's steps instead of from them (benchmarks/results/design-choices.md), and the
messages wait in its subscriptions' queues meanwhile.
"""
from __future__ import annotations

import importlib
import os
import sys
import time
from dataclasses import dataclass

from rclpy.node import Node

from ha_msgs_py import qos, topics
from ha_msgs_py.fields import check_fields, described, ros_params
from ha_msgs_py.node_main import run_node
from ha_msgs_py.params import declare_all

from .bag import BagWriter

__all__ = ["RecorderConfig", "RecorderNode", "main", "message_class", "recorder_process"]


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
        for name, i in recorded:
            self.create_subscription(message_class(i.type), i.name,
                                     lambda data, t=name: self._on_message(t, data),
                                     qos.qos_for(i.name), raw=True)
        self.get_logger().info(f"recording {len(recorded)} topics into {self.writer.path}")

    def _on_message(self, topic: str, data: bytes) -> None:
        if not self.writer.closed:
            self.writer.write(topic, data, time.time_ns())
            self.last[topic] = data

    def publishers_seen(self, names) -> bool:
        """Whether every topic of ``names`` (relative, as in ha_msgs_py.topics) has a publisher
        in this node's view of the graph (so that its subscription has matched it)."""
        return all(self.count_publishers(name) > 0 for name in names)

    def close(self) -> None:
        """Finish the bag (metadata.yaml); later messages are not recorded."""
        if not self.writer.closed:
            self.writer.close()
            self.get_logger().info(f"bag {self.writer.path}: {sum(self.writer.counts.values())} "
                                   f"messages")

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def recorder_process() -> RecorderNode:
    """The recorder as its process's only node (``nice`` applies)."""
    return RecorderNode(own_process=True)


def main(args=None) -> int:
    """``ros2 run ha_lab record --ros-args -p bag:=DIR``."""
    return run_node(recorder_process, "recorder", args, config=RecorderConfig, executable="record")


if __name__ == "__main__":
    sys.exit(main())
