"""Episodes as rosbag2 bags with MCAP storage (``metadata.yaml`` + one ``.mcap``), the format that
``ros2 bag info``, ``ros2 bag play`` and Foxglove open. No rclpy here: messages come in and go
out as the CDR bytes that were on the wire (``ha_lab.recorder`` subscribes raw: the bytes are
those ``rclpy.serialization.serialize_message`` makes of the message, up to the alignment padding,
which the middleware need not zero and no reader looks at).

Written with ``rosbags`` (rosbag2 format version 9, its MCAP storage plugin), which writes the
metadata.yaml and the message definitions (from its ROS 2 Jazzy type store) itself; read back
with the same library. ``mcap`` + ``mcap-ros2-support`` could write the MCAP file too, but
metadata.yaml would then be ours to write; both are well within a step's budget per write
(benchmarks/results/design-choices.md), so rosbags, which writes the whole rosbag2 directory.

Topic names in a bag are the resolved ones (``/ha/camera/image``, or ``/cell1/ha/...`` in a
namespace); each topic records the QoS its publishers offer (from :mod:`ha_msgs_py.qos`), so
``ros2 bag play`` re-publishes the latched topics latched.
"""
from __future__ import annotations

import atexit
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from ha_msgs_py.errors import OperationError, UsageError

__all__ = ["BAG_VERSION", "BagMessage", "BagWriter", "bag_counts", "read_bag"]

#: rosbag2 metadata version written (Jazzy's)
BAG_VERSION = 9


@lru_cache(maxsize=1)
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _qos(profile):
    """An rclpy QoSProfile (or anything with its policy enums and depth) -> rosbags' Qos."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    never = QosTime(0, 0)  # rmw's "unspecified": no deadline, no lifespan
    return Qos(QosHistory(int(profile.history.value)), int(profile.depth),
               QosReliability(int(profile.reliability.value)),
               QosDurability(int(profile.durability.value)), never, never,
               QosLiveliness.AUTOMATIC, never, False)


class BagWriter:
    """A new bag at ``path`` (which must not exist) holding ``topics``: (resolved name, ROS type
    such as ``sensor_msgs/msg/Image``, offered QoS profile) each. ``counts`` is per topic."""

    def __init__(self, path: str | os.PathLike, topics: Iterable[tuple[str, str, object]]) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.errors import WriterError

        self.path = Path(path)
        if self.path.exists():
            raise UsageError(f"bag {self.path} exists already; name a new directory")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        try:
            self._writer.open()
            self._connections = {
                name: self._writer.add_connection(name, msgtype, typestore=_typestore(),
                                                  offered_qos_profiles=[_qos(profile)])
                for name, msgtype, profile in topics}
        except (WriterError, KeyError) as exc:
            raise OperationError(f"bag {self.path}: {exc}") from None
        self.counts = dict.fromkeys(self._connections, 0)
        self.closed = False
        # a Ctrl-C before the owner could take the writer (a node's constructor) still finishes it
        atexit.register(self.close)

    def write(self, topic: str, data: bytes, t_ns: int) -> None:
        """One message's CDR bytes, received at ``t_ns`` (ns since the epoch)."""
        self._writer.write(self._connections[topic], int(t_ns), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Finish the MCAP file and write metadata.yaml (once; later calls do nothing)."""
        if not self.closed:
            self.closed = True
            atexit.unregister(self.close)
            self._writer.close()

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: its topic, ROS type, receive time (ns) and CDR bytes."""

    topic: str
    msgtype: str
    t_ns: int
    data: bytes


def _reader(path):
    from rosbags.rosbag2 import Reader

    if not (Path(path) / "metadata.yaml").is_file():
        raise OperationError(f"{path} is no rosbag2 bag (no metadata.yaml)")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds; one line names it
        raise OperationError(f"bag {path}: {type(exc).__name__}: {exc}") from None
    return reader


def read_bag(path: str | os.PathLike, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """The messages of a bag in receive order (only ``topics``' when given)."""
    reader = _reader(path)
    try:
        wanted = None if topics is None else set(topics)
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not conns:  # rosbags reads every connection when given none
            return
        for conn, t_ns, data in reader.messages(connections=conns):
            if wanted is None or conn.topic in wanted:  # rosbags' own filter is not to be trusted
                yield BagMessage(conn.topic, conn.msgtype, int(t_ns), bytes(data))
    finally:
        reader.close()


def bag_counts(path: str | os.PathLike) -> dict[str, int]:
    """Messages per topic, as metadata.yaml records them."""
    reader = _reader(path)
    try:
        counts: dict[str, int] = {}
        for c in reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
        return counts
    finally:
        reader.close()
