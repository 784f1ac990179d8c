"""QoS profiles of HA's topics (names in ha_msgs_py.topics.INTERFACE).

* ``CAMERA``: the sensor-data profile (BEST_EFFORT, VOLATILE, depth 5). Both ends must use it: a
  RELIABLE subscriber does not match a BEST_EFFORT publisher, so a third-party viewer has to
  subscribe best effort too.
* ``LATCHED``: RELIABLE + TRANSIENT_LOCAL, depth 1. A late or restarted subscriber gets the last
  sample at once (goal image, slot states, episode status).
* ``ACTION``: RELIABLE + VOLATILE. A late subscriber must never get an old action (it would be
  stale anyway; the sim bridge checks stamps).
* ``DEFAULT``: rclpy's default (RELIABLE + VOLATILE, depth 10), what diagnostic tools expect.
* ``GOAL_IN``: RELIABLE + VOLATILE, depth 5: the sim bridge's subscription to submitted goals.
  A volatile subscription matches volatile publishers (``ros2 topic pub`` and rclpy's default
  QoS) and latched ones alike; the sim bridge re-publishes the goal it adopts on ``LATCHED``, so a
  late or restarted perception node still gets it.
"""
from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from . import topics

__all__ = ["ACTION", "CAMERA", "DEFAULT", "GOAL_IN", "LATCHED", "qos_for"]

CAMERA = QoSProfile(
    history=qos_profile_sensor_data.history,
    depth=qos_profile_sensor_data.depth,
    reliability=qos_profile_sensor_data.reliability,
    durability=qos_profile_sensor_data.durability,
)


def _reliable(depth: int, durability: DurabilityPolicy) -> QoSProfile:
    """RELIABLE, keeping the last ``depth`` samples, with ``durability``."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=durability)


LATCHED = _reliable(1, DurabilityPolicy.TRANSIENT_LOCAL)
ACTION = _reliable(10, DurabilityPolicy.VOLATILE)
DEFAULT = _reliable(10, DurabilityPolicy.VOLATILE)  # rclpy's default, a profile of its own
GOAL_IN = _reliable(5, DurabilityPolicy.VOLATILE)

_PROFILES = {"CAMERA": CAMERA, "LATCHED": LATCHED, "ACTION": ACTION, "DEFAULT": DEFAULT,
             "GOAL_IN": GOAL_IN}


def qos_for(topic: str) -> QoSProfile:
    """The profile of one of HA's topics (ha_msgs_py.topics); KeyError for anything else."""
    for item in topics.INTERFACE:
        if item.name == topic and item.qos in _PROFILES:
            return _PROFILES[item.qos]
    raise KeyError(f"{topic!r} is not one of HA's topics")
