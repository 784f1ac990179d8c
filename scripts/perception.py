#!/usr/bin/env python3
"""Start dSLATE perception (camera and goal images -> slot states).

The same node as `ros2 run ha_perception perception` on a ROS 2 Jazzy install; here it runs on the
pip-only install. ROS arguments pass through, e.g.::

    .venv/bin/python scripts/perception.py --ros-args -p key:=value

DDS discovery stays on this host unless ROS_AUTOMATIC_DISCOVERY_RANGE is set (docs/ROS.md).
"""
import os
import sys

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # before rclpy is imported

from ha_perception.node import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv))
