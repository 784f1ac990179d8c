"""A bag's messages back onto their topics, as ``ros2 bag play`` plays them, for installs without
rosbag2 (``rosbag2_py`` is not on pip): ``ha bag play BAG`` (:mod:`ha_lab.cli.bag`).

Each topic gets a publisher of its recorded type with its recorded QoS (reliability, durability,
history and depth of the first offered profile; where the recorded profiles disagree, or keep no
depth, rclpy's default history of 10, as rosbag2 falls back), so latched topics play latched
and RViz, Foxglove and the nodes see the bag live. Messages go out raw (the recorded CDR bytes:
rclpy publishers take bytes) at their recorded receive times, scaled by ``rate``; with
``clock_hz`` a ``/clock`` publisher (``rosgraph_msgs/Clock``, best effort, depth 1, as rclcpp's
``ClockQoS``) says the bag's time that often, as ``ros2 bag play --clock`` does. A topic whose
type is not installed here is named and left out.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ha_msgs_py.errors import UsageError

from .bag_read import Bag
from .recorder import message_class

__all__ = ["BagPlayer", "playback_qos"]

_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE,
                "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"transient_local": DurabilityPolicy.TRANSIENT_LOCAL,
               "volatile": DurabilityPolicy.VOLATILE}
#: rmw's default history depth (what rosbag2 plays with where the recording keeps none)
DEFAULT_DEPTH = 10


def playback_qos(profiles: list[dict]) -> QoSProfile:
    """The QoS to play a topic with, from its offered profiles (version 9 dicts; module doc)."""
    same = {(p["reliability"], p["durability"]) for p in profiles}
    if len(same) != 1:
        return QoSProfile(depth=DEFAULT_DEPTH)
    p = profiles[0]
    keep_last = p["history"] == "keep_last" and p["depth"] > 0
    out = QoSProfile(history=HistoryPolicy.KEEP_LAST,
                     depth=p["depth"] if keep_last else DEFAULT_DEPTH)
    if p["reliability"] in _RELIABILITY:
        out.reliability = _RELIABILITY[p["reliability"]]
    if p["durability"] in _DURABILITY:
        out.durability = _DURABILITY[p["durability"]]
    return out


class BagPlayer:
    """Publishers on ``node`` for ``bag``'s topics (``topics``' only, when given); :meth:`play`
    plays them. ``left_out`` names each topic that cannot be played here, and why."""

    def __init__(self, node, bag: Bag, topics: Iterable[str] | None = None,
                 clock_hz: float = 0.0) -> None:
        wanted = None if topics is None else list(topics)
        unknown = sorted(set(wanted or ()) - set(bag.topics))
        if unknown:
            raise UsageError(f"bag {bag.path} has no topic {', '.join(unknown)} (it has "
                             f"{', '.join(sorted(bag.topics))})")
        if not clock_hz >= 0:
            raise UsageError(f"the clock rate must be >= 0 Hz, got {clock_hz}")
        self.node, self.bag = node, bag
        self.publishers, self.left_out = {}, {}
        for name, info in bag.topics.items():
            if wanted is not None and name not in wanted or name == "/clock" and clock_hz:
                continue
            try:
                cls = message_class(info.type)
            except (ImportError, AttributeError, ValueError):
                self.left_out[name] = f"its type {info.type} is not installed here"
                continue
            self.publishers[name] = node.create_publisher(
                cls, name, playback_qos(info.offered_qos_profiles))
        self.clock = None
        self.clock_period = 1.0 / clock_hz if clock_hz else 0.0
        if clock_hz:
            from rosgraph_msgs.msg import Clock

            self.clock = node.create_publisher(
                Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))

    def _tick(self, bag_ns: int) -> None:
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock

        self.clock.publish(Clock(clock=Time(sec=bag_ns // 10**9, nanosec=bag_ns % 10**9)))

    def play(self, rate: float = 1.0, loop: bool = False,
             stop: threading.Event | None = None, now: Callable[[], float] = time.monotonic,
             sleep: Callable[[float], object] = time.sleep) -> int:
        """Publish the messages at their recorded times / ``rate`` (again from the start while
        ``loop``), until the end or ``stop`` is set; the number published."""
        if not rate > 0:
            raise UsageError(f"the rate must be > 0, got {rate}")
        stop = stop or threading.Event()
        published = 0
        while not stop.is_set():
            published += self._once(rate, stop, now, sleep)
            if not loop or not self.publishers:
                break
        return published

    def _once(self, rate, stop, now, sleep) -> int:
        published, start, t0 = 0, None, 0
        next_tick = None
        for m in self.bag.messages(self.publishers):
            if start is None:
                start, t0, next_tick = now(), m.t_ns, now()
            due = start + (m.t_ns - t0) / 1e9 / rate
            while not stop.is_set():
                wait = due - now()
                if self.clock is not None and next_tick <= now():
                    self._tick(t0 + int((now() - start) * rate * 1e9))
                    next_tick += self.clock_period
                    if next_tick < now():  # fell behind: no burst of late ticks
                        next_tick = now() + self.clock_period
                if wait <= 0:
                    break
                sleep(max(0.0, min(wait, next_tick - now())) if self.clock is not None
                      else wait)
            if stop.is_set():
                break
            self.publishers[m.topic].publish(m.data)
            published += 1
        return published
