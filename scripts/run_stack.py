#!/usr/bin/env python3
"""Run HA's whole ROS 2 stack (sim bridge -> perception -> planner) for whole episodes.

A thin front over :func:`ha_lab.cli.run_stack.main` (its flags: ``--help``).
"""
import os
import sys

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # before rclpy is imported

from ha_lab.cli.run_stack import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
