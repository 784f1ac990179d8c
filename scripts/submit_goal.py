#!/usr/bin/env python3
"""``scripts/submit_goal.py GOAL.png ...``: ``ros2 run ha_sim_bridge submit_goal`` without a colcon
build (the code is ``ha_sim_bridge.submit_goal``)."""
import sys

from ha_sim_bridge.submit_goal import main

if __name__ == "__main__":
    sys.exit(main())
