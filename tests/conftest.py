"""Shared test set-up. DDS stays on this host, and each test run gets its own ROS domain.

Both must be set before anything imports rclpy, hence here (pytest loads conftest first).
scripts/test.sh may pass a ROS_DOMAIN_ID; otherwise the process id picks one of 1..101.
"""
import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 101))
os.environ.setdefault("MUJOCO_GL", "egl")
