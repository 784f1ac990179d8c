#!/usr/bin/env python3
"""Start the sim bridge (one of HA's envs behind the camera, goal, action and status topics):
``ros2 run ha_sim_bridge sim_bridge`` on the pip-only install, ROS arguments passed through
(docs/ROS.md), e.g. ``.venv/bin/python scripts/sim_bridge.py --ros-args -p objects:=5``."""
import sys

from ha_msgs_py.node_main import run_script

if __name__ == "__main__":
    sys.exit(run_script("ha_sim_bridge.node"))
