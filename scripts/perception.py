#!/usr/bin/env python3
"""Start dSLATE perception (camera and goal images -> slot states): ``ros2 run ha_perception
perception`` on the pip-only install, ROS arguments passed through (docs/ROS.md), e.g.
``.venv/bin/python scripts/perception.py --ros-args -p checkpoint:=PATH``."""
import sys

from ha_msgs_py.node_main import run_script

if __name__ == "__main__":
    sys.exit(run_script("ha_perception.node"))
