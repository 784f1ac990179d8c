"""Reading rosbag2 bags with MCAP storage (ours, :mod:`ha_lab.bag`, and rosbag2's own), also the
ones a crash left unfinished. No rclpy here.

:func:`open_bag` takes the bag's topics and counts from metadata.yaml where the bag is whole
(metadata.yaml there, every MCAP file ending in its footer). Otherwise (a ``kill -9``, a full
disk, a file cut short) it scans the MCAP records up to the last complete chunk and rebuilds the
metadata from them: the channels name each topic, its type, QoS and hash. ``Bag.recovered`` is
then the one line that says so (how many messages, from which file, what was dropped);
:func:`read_bag` and :func:`bag_counts` pass it to ``report`` (stderr by default). Every chunk's
CRC is checked as it is read; a chunk that fails it, or that cannot be decoded, is refused by
name (file and byte offset) with :class:`~ha_msgs_py.errors.OperationError`.

Messages come in file order, which is the order the recorder received them in.
"""
from __future__ import annotations

import os
import struct
import sys
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from ha_msgs_py.errors import OperationError, UsageError

from .bag_format import TopicInfo, parse_metadata, parse_qos

__all__ = ["Bag", "BagMessage", "bag_counts", "open_bag", "read_bag"]

MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")
_FOOTER = struct.Struct("<BQQQI")  # opcode, length (20), summary start, offsets start, CRC
_OP = {"header": 0x01, "footer": 0x02, "schema": 0x03, "channel": 0x04, "message": 0x05,
       "chunk": 0x06, "metadata": 0x0C, "data_end": 0x0F}


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: its topic, ROS type, receive time (ns) and CDR bytes."""

    topic: str
    msgtype: str
    t_ns: int
    data: bytes


class _Truncated(Exception):
    """The file ends inside a record (the record starting at ``args[0]``)."""


def _stream(body: bytes):
    from io import BytesIO

    from mcap.data_stream import ReadDataStream

    return ReadDataStream(BytesIO(body))


def has_footer(path: Path) -> bool:
    """Whether the MCAP file ends in its footer and closing magic (it was finished)."""
    size = path.stat().st_size
    if size < 2 * len(MAGIC) + _FOOTER.size:
        return False
    with open(path, "rb") as f:
        f.seek(size - len(MAGIC) - _FOOTER.size)
        tail = f.read()
    opcode, length, *_ = _FOOTER.unpack(tail[:_FOOTER.size])
    return opcode == _OP["footer"] and length == 20 and tail[_FOOTER.size:] == MAGIC


class _File:
    """One MCAP file's records in order (the data section), chunks opened and CRC-checked."""

    def __init__(self, bag: Path, path: Path, finished: bool) -> None:
        self.bag, self.path, self.finished = bag, path, finished
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, TopicInfo] = {}
        self.distro = ""
        self.end = 0  #: where the records that were read end (the rest is dropped or summary)
        self.whole = False  #: the data section was read to its end record
        self.size = path.stat().st_size

    def _corrupt(self, offset: int, why: str) -> OperationError:
        return OperationError(f"bag {self.bag}: {self.path.name}: the chunk at byte {offset} is "
                              f"corrupt ({why}); refusing it")

    def _channel(self, body: bytes, offset: int) -> None:
        from mcap.records import Channel

        c = Channel.read(_stream(body))
        try:
            profiles = parse_qos(c.metadata.get("offered_qos_profiles", ""))
        except UsageError as exc:
            raise self._corrupt(offset, f"channel {c.topic}: {exc}") from None
        self.channels[c.id] = TopicInfo(c.topic, self.schemas.get(c.schema_id, ""),
                                        c.message_encoding, profiles,
                                        c.metadata.get("topic_type_hash", ""))

    def _inner(self, data: bytes, offset: int) -> Iterator[tuple[int, int, bytes]]:
        """(channel id, log time, data) of each message in a chunk's records."""
        from mcap.records import Schema

        at = 0
        try:
            while at < len(data):
                opcode, length = _HEAD.unpack_from(data, at)
                body = data[at + 9:at + 9 + length]
                if len(body) < length:
                    raise ValueError(f"a record at {at} runs past the chunk's end")
                if opcode == _OP["message"]:
                    channel, _, log_time = struct.unpack_from("<HIQ", body)
                    yield channel, log_time, body[22:]
                elif opcode == _OP["schema"]:
                    s = Schema.read(_stream(body))
                    self.schemas[s.id] = s.name
                elif opcode == _OP["channel"]:
                    self._channel(body, offset)
                at += 9 + length
        except (struct.error, ValueError, UnicodeDecodeError) as exc:
            raise self._corrupt(offset, str(exc)) from None

    def _chunk(self, body: bytes, offset: int) -> Iterator[tuple[int, int, bytes]]:
        try:
            _, _, size, crc, n = struct.unpack_from("<QQQII", body)
            compression = body[32:32 + n].decode()
            (length,) = struct.unpack_from("<Q", body, 32 + n)
            data = body[40 + n:40 + n + length]
            if compression == "zstd":
                import zstandard

                data = zstandard.decompress(data, size)
            elif compression == "lz4":
                import lz4.frame

                data = lz4.frame.decompress(data)
            elif compression:
                raise ValueError(f"unknown compression {compression!r}")
        except Exception as exc:  # noqa: BLE001 - any decoder's complaint: the chunk is bad
            raise self._corrupt(offset, f"{type(exc).__name__}: {exc}") from None
        if len(data) != size:
            raise self._corrupt(offset, f"{len(data)} bytes, {size} recorded")
        if crc and zlib.crc32(data) != crc:
            raise self._corrupt(offset, f"CRC {zlib.crc32(data):#010x}, {crc:#010x} recorded")
        yield from self._inner(data, offset)

    def _records(self, f) -> Iterator[tuple[int, int, bytes]]:
        """(opcode, offset, body) of each record of the data section; _Truncated at a record
        the file ends in."""
        if f.read(len(MAGIC)) != MAGIC:
            raise OperationError(f"bag {self.bag}: {self.path.name} is no MCAP file")
        offset = len(MAGIC)
        while True:
            head = f.read(9)
            if len(head) < 9:
                raise _Truncated(offset)
            opcode, length = _HEAD.unpack(head)
            if length > self.size - offset - 9:
                raise _Truncated(offset)
            body = f.read(length)
            if len(body) < length:
                raise _Truncated(offset)
            yield opcode, offset, body
            offset += 9 + length
            self.end = offset
            if opcode in (_OP["data_end"], _OP["footer"]):
                self.whole = True
                return

    def messages(self) -> Iterator[tuple[TopicInfo, int, bytes]]:
        """(topic, log time, data) of every message in the file, in file order."""
        from mcap.records import Metadata, Schema

        with open(self.path, "rb") as f:
            records = self._records(f)
            while True:
                try:
                    opcode, offset, body = next(records)
                except StopIteration:
                    return
                except _Truncated as cut:
                    if self.finished or not self._unwritten(f, cut.args[0]):
                        raise self._corrupt(cut.args[0], "it runs past the end of the "
                                            "file") from None
                    return
                if opcode == _OP["chunk"]:
                    found = self._chunk(body, offset)
                elif opcode == _OP["message"]:
                    channel, _, log_time = struct.unpack_from("<HIQ", body)
                    found = iter([(channel, log_time, body[22:])])
                else:
                    if opcode == _OP["schema"]:
                        s = Schema.read(_stream(body))
                        self.schemas[s.id] = s.name
                    elif opcode == _OP["channel"]:
                        self._channel(body, offset)
                    elif opcode == _OP["metadata"]:
                        self._metadata(Metadata.read(_stream(body)))
                    continue
                for channel, log_time, data in found:
                    if channel not in self.channels:
                        raise self._corrupt(offset, f"a message on channel {channel}, "
                                                    f"which no channel record declares")
                    yield self.channels[channel], log_time, data

    def _unwritten(self, f, offset: int) -> bool:
        """Whether the file from ``offset`` on is what a crash leaves: a record cut short, or
        space the file system allotted and never filled (zeros)."""
        f.seek(offset)
        rest = f.read(self.size - offset)  # as it was at open: a live recording grows
        if len(rest) < 9 or not rest.strip(b"\0"):
            return True
        _, length = _HEAD.unpack_from(rest)
        return length > len(rest) - 9

    def _metadata(self, record) -> None:
        import yaml

        if record.name == "rosbag2":
            try:
                doc = yaml.safe_load(record.metadata.get("serialized_metadata", ""))
            except yaml.YAMLError:
                return  # the distro is all that is read from it: metadata.yaml or the name do
            if isinstance(doc, dict):
                self.distro = str(doc.get("ros_distro") or "") or self.distro


class Bag:
    """An opened bag (module doc): ``topics`` by name (:class:`TopicInfo`, with counts),
    ``files``, ``start_ns`` / ``end_ns`` (receive times; 0 without messages), ``ros_distro``,
    ``version``, ``size`` (bytes of its files) and ``recovered`` (None, or what was recovered)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        meta, self.files = self._files()
        self.version = meta["version"] if meta else 9
        self.storage_identifier = "mcap"
        self.ros_distro = meta["ros_distro"] if meta else ""
        self.size = sum(f.stat().st_size for f in self.files)
        finished = {f: has_footer(f) for f in self.files}
        self.recovered: str | None = None
        if meta and all(finished.values()):
            self.topics = {t.name: t for t in meta["topics"]}
            self.start_ns = meta["starting_time"]
            self.end_ns = self.start_ns + meta["duration"]
            return
        self._rebuild(meta, finished)

    def _files(self) -> tuple[dict | None, list[Path]]:
        p = self.path
        if p.is_file() and p.suffix == ".mcap":
            return None, [p]
        if not (p / "metadata.yaml").is_file():
            files = sorted(p.glob("*.mcap")) if p.is_dir() else []
            if not files:
                raise OperationError(f"{p} is no rosbag2 bag (no metadata.yaml)")
            return None, files
        try:
            meta = parse_metadata((p / "metadata.yaml").read_text())
        except (UsageError, UnicodeDecodeError) as exc:
            raise OperationError(f"bag {p}: metadata.yaml: {exc}") from None
        if meta["storage_identifier"] != "mcap":
            raise OperationError(f"bag {p} has {meta['storage_identifier']} storage; only MCAP "
                                 f"bags are read here")
        files = [p / f for f in meta["relative_file_paths"]]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise OperationError(f"bag {p}: metadata.yaml names files that are not there: "
                                 f"{', '.join(missing)}")
        return meta, files

    def _rebuild(self, meta: dict | None, finished: dict[Path, bool]) -> None:
        """Topics and counts from the MCAP records (module doc), and the line that says so."""
        counts: dict[str, int] = {}
        topics: dict[str, TopicInfo] = {t.name: t for t in meta["topics"]} if meta else {}
        times, dropped, distro = [], [], ""
        for path in self.files:
            f = _File(self.path, path, finished[path])
            for topic, t_ns, _ in f.messages():
                counts[topic.name] = counts.get(topic.name, 0) + 1
                times.append(t_ns)
            for c in f.channels.values():
                topics.setdefault(c.name, c)
            distro = distro or f.distro
            if not finished[path]:
                dropped.append(f"{path.name} (no footer: " + (
                    "its data section is whole)" if f.whole else
                    "it ends after a complete record)" if f.end == f.size else
                    f"its last {f.size - f.end} bytes, an unfinished record, dropped)"))
        self.topics = {name: t.counted(counts.get(name, 0)) for name, t in topics.items()}
        self.start_ns, self.end_ns = (min(times), max(times)) if times else (0, 0)
        self.ros_distro = self.ros_distro or distro
        n = sum(counts.values())
        if self.path.is_file() and not dropped:
            return  # a finished .mcap named directly: nothing was recovered
        why = ("no metadata.yaml" if meta is None else
               f"metadata.yaml counts {meta['message_count']} messages")
        self.recovered = (f"bag {self.path}: recovered {n} messages from "
                          f"{', '.join(dropped) or ', '.join(p.name for p in self.files)}; "
                          f"{why}: metadata rebuilt from the MCAP file")

    @property
    def message_count(self) -> int:
        return sum(t.message_count for t in self.topics.values())

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """The messages in file order (only ``topics``' when given)."""
        wanted = None if topics is None else set(topics)
        for path in self.files:
            for topic, t_ns, data in _File(self.path, path, has_footer(path)).messages():
                if wanted is None or topic.name in wanted:
                    yield BagMessage(topic.name, topic.type, t_ns, bytes(data))


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


def open_bag(path: str | os.PathLike, report: Callable[[str], None] | None = _stderr) -> Bag:
    """The bag at ``path`` (a bag directory, or one ``.mcap`` file); ``report`` gets the line of
    what was recovered, if anything was (None: nobody)."""
    bag = Bag(path)
    if bag.recovered and report is not None:
        report(bag.recovered)
    return bag


def read_bag(path: str | os.PathLike, topics: Iterable[str] | None = None,
             report: Callable[[str], None] | None = _stderr) -> Iterator[BagMessage]:
    """The messages of a bag in receive order (only ``topics``' when given)."""
    yield from open_bag(path, report).messages(topics)


def bag_counts(path: str | os.PathLike,
               report: Callable[[str], None] | None = _stderr) -> dict[str, int]:
    """Messages per topic: metadata.yaml's, or the MCAP file's where the bag is unfinished."""
    return {name: t.message_count for name, t in open_bag(path, report).topics.items()}
