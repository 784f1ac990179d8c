#!/usr/bin/env python3
"""Start the planner (slot states -> pick-and-place actions, Alg. 2): ``ros2 run ha_planner
planner`` on the pip-only install, ROS arguments passed through (docs/ROS.md), e.g.
``.venv/bin/python scripts/planner.py --ros-args -p mode:=auto``."""
import sys

from ha_msgs_py.node_main import run_script

if __name__ == "__main__":
    sys.exit(run_script("ha_planner.node"))
