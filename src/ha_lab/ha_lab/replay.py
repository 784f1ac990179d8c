"""Replay a recorded episode's camera and goal frames into a running perception (and planner), to
debug perception offline: ``ha replay BAG`` (:mod:`ha_lab.cli.replay`).

A bag from ``ha_lab.recorder`` holds the images the sim bridge published and the slot states
perception made of them, each stamped like its image. :func:`replay_plan` takes the frames
(each goal and camera image once, a re-publication of the same stamp dropped) and the episode
statuses in their recorded order; :class:`ReplayNode` publishes them one at a time, with the
recorded QoS, and waits for perception's slot states of each frame before the next (the camera
is best effort, so a frame goes out again every ``resend`` s until they come). Each frame's
replayed slot states are compared with the recorded ones (:class:`FrameResult`: the largest
absolute difference of z, s and attn; perception must run with the recorded slot count, which
:func:`recorded_slots` tells, and the first frame whose shapes differ ends the replay: every
later one would differ the same way). The statuses let a planner in ``mode:=auto`` act (and
draw its markers) as it did; no sim bridge should run, or it would execute those actions.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.task import Future
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import String

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import msg_to_entities, stamp_ns
from ha_msgs_py.entities import Entities
from ha_msgs_py.entities_info import msg_to_entities_info
from ha_msgs_py.errors import CodecError, OperationError

from .bag import read_bag

__all__ = ["Frame", "FrameResult", "ReplayNode", "recorded_slots", "recorded_source",
           "replay_plan"]

#: image stream -> (image topic, slot-state topic)
STREAMS = {"goal": (topics.GOAL_IMAGE, topics.GOAL_ENTITIES),
           "camera": (topics.CAMERA_IMAGE, topics.CURRENT_ENTITIES)}


@dataclass(frozen=True)
class Frame:
    """One thing to publish: an image (``stream`` goal | camera) or a status (``"status"``), its
    stamp, its CDR bytes and, for an image, the slot states recorded for it (None: none) and the
    entity source (oracle | dslate) the bag's entities info names for them."""

    stream: str
    stamp: int
    data: bytes
    recorded: Entities | None = None
    source: str | None = None


@dataclass(frozen=True)
class FrameResult:
    """A replayed frame: max |replayed - recorded| of z, s and attn (None: nothing to compare)."""

    stream: str
    stamp: int
    diff: dict[str, float] | None
    note: str = ""  #: why the slot states cannot be compared (the diff is then inf)

    @property
    def worst(self) -> float:
        """The largest difference; inf where any is not finite (NaN included)."""
        if not self.diff:
            return 0.0
        return max(v if math.isfinite(v) else math.inf for v in self.diff.values())


def _resolved(topic: str, namespace: str) -> str:
    return namespace.rstrip("/") + "/" + topic


def replay_plan(bag, namespace: str = "") -> list[Frame]:
    """The frames of ``bag`` in receive order (module doc); the topics of ``namespace``'s
    stack."""
    by_topic = {_resolved(img, namespace): stream for stream, (img, _) in STREAMS.items()}
    slots = {_resolved(ent, namespace): stream for stream, (_, ent) in STREAMS.items()}
    status_topic = _resolved(topics.EPISODE_STATUS, namespace)
    info_topic = _resolved(topics.ENTITIES_INFO, namespace)
    recorded: dict[tuple[str, int], Entities] = {}
    raw: list[tuple[str, int, bytes]] = []
    seen: set[tuple[str, int]] = set()
    source = None  # the newest entities info's
    for m in read_bag(bag, [*by_topic, *slots, status_topic, info_topic]):
        if m.topic == info_topic:
            try:
                source = msg_to_entities_info(_decode(bag, m, String)).source
            except CodecError as exc:
                raise OperationError(f"bag {bag}: {m.topic} at {m.t_ns}: {exc}") from None
        elif m.topic in slots:
            msg = _decode(bag, m, PointCloud2)
            try:
                recorded[(slots[m.topic], stamp_ns(msg))] = msg_to_entities(msg)
            except CodecError as exc:
                raise OperationError(f"bag {bag}: {m.topic} at {m.t_ns}: {exc}") from None
        elif m.topic == status_topic:
            raw.append(("status", stamp_ns(_decode(bag, m, DiagnosticArray)), m.data))
        else:
            key = (by_topic[m.topic], stamp_ns(_decode(bag, m, Image)))
            if key not in seen:
                seen.add(key)
                raw.append((*key, m.data))
    frames = [Frame(s, t, d, recorded.get((s, t)), source if (s, t) in recorded else None)
              for s, t, d in raw]
    if not any(f.stream == "camera" for f in frames):
        raise OperationError(f"bag {bag} holds no camera images on "
                             f"{_resolved(topics.CAMERA_IMAGE, namespace)}")
    return frames


def _decode(bag, m, msg_type):
    """``m``'s message; a message that is no CDR of ``msg_type`` is one line naming it."""
    try:
        return deserialize_message(m.data, msg_type)
    except Exception as exc:  # noqa: BLE001 - rclpy raises its RMWError (and others) on bad CDR
        raise OperationError(f"bag {bag}: the {m.topic} message at {m.t_ns} ns is no CDR "
                             f"{msg_type.__name__} ({type(exc).__name__})") from None


def recorded_slots(frames: list[Frame]) -> int | None:
    """The slot count K of the recorded slot states (None: none recorded)."""
    return next((f.recorded.num_slots for f in frames if f.recorded is not None), None)


def recorded_source(frames: list[Frame]) -> str | None:
    """The entity source (oracle | dslate) of the recorded slot states (None: none recorded, or
    no entities info)."""
    return next((f.source for f in frames if f.recorded is not None), None)


def _compare(stream: str, stamp: int, replayed: Entities, recorded: Entities) -> FrameResult:
    shapes = {n: (getattr(replayed, n).shape, getattr(recorded, n).shape)
              for n in ("z", "s", "attn")}
    if any(a != b for a, b in shapes.values()):
        fix = (f"perceive with the recorded num_slots ({recorded.num_slots})"
               if replayed.num_slots != recorded.num_slots else
               "the slot states were recorded from another checkpoint")
        return FrameResult(stream, stamp, dict.fromkeys(shapes, float("inf")),
                           f"shapes differ (replayed, recorded): {shapes}; {fix}")
    return FrameResult(stream, stamp, {n: float(np.max(np.abs(getattr(replayed, n)
                                                               - getattr(recorded, n))))
                                       for n in shapes})


class ReplayNode(Node):
    """Publishes a plan's frames (module doc). ``**kwargs`` go to Node (e.g. ``context=``)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("ha_replay", **kwargs)
        self._pub = {"goal": self.create_publisher(Image, topics.GOAL_IMAGE, qos.LATCHED),
                     "camera": self.create_publisher(Image, topics.CAMERA_IMAGE, qos.CAMERA),
                     "status": self.create_publisher(DiagnosticArray, topics.EPISODE_STATUS,
                                                     qos.LATCHED)}
        self.slots: dict[tuple[str, int], Entities] = {}  #: replayed slot states by stream, stamp
        for stream, (_, topic) in STREAMS.items():
            self.create_subscription(PointCloud2, topic,
                                     lambda m, s=stream: self._on_slots(s, m), qos.LATCHED)

    def _on_slots(self, stream: str, msg: PointCloud2) -> None:
        self.slots[(stream, stamp_ns(msg))] = msg_to_entities(msg)

    def _spin_until(self, executor, predicate, timeout: float, what: str,
                    every=None, period: float = 0.1) -> None:
        future, last = Future(), [0.0]

        def check() -> None:
            if future.done():
                return
            if predicate():
                future.set_result(True)
            elif every is not None and time.monotonic() - last[0] >= period:
                last[0] = time.monotonic()
                every()

        timer = self.create_timer(0.005, check)
        try:
            check()
            executor.spin_until_future_complete(future, timeout_sec=timeout)
        finally:
            self.destroy_timer(timer)
        if not future.done():
            raise OperationError(f"timed out after {timeout:.0f} s waiting for {what}")

    def wait_for_perception(self, executor, timeout: float) -> None:
        """Until something subscribes the camera topic (a perception node is up)."""
        self._spin_until(executor, lambda: self.count_subscribers(topics.CAMERA_IMAGE) > 0,
                         timeout, "a perception node (a subscriber of the camera topic)")

    def play(self, executor, frames: list[Frame], timeout: float = 30.0,
             resend: float = 0.2, report=None) -> list[FrameResult]:
        """Publish ``frames`` in order, each image until its slot states come; the results."""
        results = []
        for f in frames:
            pub = self._pub[f.stream]
            pub.publish(f.data)
            if f.stream == "status":
                continue
            key = (f.stream, f.stamp)
            self._spin_until(executor, lambda: key in self.slots, timeout,
                             f"perception's slot states of the {f.stream} image {f.stamp}",
                             every=lambda: pub.publish(f.data), period=resend)
            result = (FrameResult(f.stream, f.stamp, None) if f.recorded is None
                      else _compare(f.stream, f.stamp, self.slots[key], f.recorded))
            results.append(result)
            if report is not None:
                report(result)
            if result.note:
                break  # another slot count: every later frame differs the same way
        return results
