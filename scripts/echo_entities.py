#!/usr/bin/env python3
"""Print HA's slot states decoded: one line per slot with its identity z, state s and mask mass.

``ros2 topic echo ha/entities/current`` shows a PointCloud2 (field names and raw bytes); this
prints what they mean::

    .venv/bin/python scripts/echo_entities.py [current|goal] [--once] [--ros-args -r __ns:=/cell1]

The topics are latched, so the newest sample arrives at once. DDS discovery stays on this host
unless ROS_AUTOMATIC_DISCOVERY_RANGE is set (docs/ROS.md).
"""
import argparse
import os
import sys

from ha_msgs_py.fields import doc_summary

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # before rclpy is imported


def describe(entities, stamp: int) -> str:
    """Slot states as text: per slot the first values of z and s and the attention mass."""
    import numpy as np

    lines = [f"stamp {stamp} ns: K={entities.num_slots}, Dz={entities.z.shape[-1]}, "
             f"Ds={entities.s.shape[-1]}, N={entities.attn.shape[-1]} tokens"]
    with np.printoptions(precision=3, suppress=True):
        for k in range(entities.num_slots):
            z, s = entities.z[k], entities.s[k]
            lines.append(f"  slot {k}: mass {entities.attn[k].sum():7.1f}  s {s[:4]}  z {z[:4]}"
                         f"{' ...' if len(z) > 4 else ''}")
    return "\n".join(lines)


def main(argv=None) -> int:
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if argv is None else [sys.argv[0], *argv]
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("which", nargs="?", default="current", choices=("current", "goal"))
    parser.add_argument("--once", action="store_true", help="print one sample and exit")
    args = parser.parse_args(remove_ros_args(argv)[1:])

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from sensor_msgs.msg import PointCloud2

    from ha_msgs_py import qos, topics
    from ha_msgs_py.codecs import msg_to_entities, stamp_ns
    from ha_msgs_py.errors import CodecError

    rclpy.init(args=argv)
    node = Node("echo_entities")
    done = []

    def show(msg) -> None:
        try:
            print(describe(msg_to_entities(msg), stamp_ns(msg)), flush=True)
        except CodecError as exc:
            print(f"undecodable slot states: {exc}", flush=True)
        done.append(True)

    topic = topics.CURRENT_ENTITIES if args.which == "current" else topics.GOAL_ENTITIES
    node.create_subscription(PointCloud2, topic, show, qos.LATCHED)
    try:
        while rclpy.ok() and not (args.once and done):
            rclpy.spin_once(node, timeout_sec=0.5)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
