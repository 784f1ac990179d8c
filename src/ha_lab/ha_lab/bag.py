"""Episodes as rosbag2 bags with MCAP storage (``metadata.yaml`` + one ``<name>_0.mcap``), laid
out as rosbag2's Jazzy MCAP storage plugin lays them out, so that ``ros2 bag info``, ``ros2 bag
play``, Foxglove and ``ha bag`` open them. No rclpy here: messages come in and go out as the CDR
bytes that were on the wire (``ha_lab.recorder`` subscribes raw).

The MCAP file (written here over the ``mcap`` library's records) has the ``ros2`` profile, one
``ros2msg`` schema per type with the full message definition, one ``cdr`` channel per topic
whose metadata holds ``offered_qos_profiles`` (rosbag2's YAML) and ``topic_type_hash``, and a
``rosbag2`` metadata record (``serialized_metadata``: the bag's metadata, ``ros_distro:
jazzy``) after the header and again at the end, as rosbag2 writes them; metadata.yaml is
version 9 (:mod:`ha_lab.bag_format`).

What a crash may cost is the open chunk and no more (rosbag2's promise):

* the schemas and channels go to disk right after the header, outside any chunk, so every
  chunk can be decoded without the summary;
* each chunk carries its CRC and is written to the file (the kernel's page cache, which a
  ``kill -9`` of the process does not lose) the moment it closes: at ``chunk_size`` bytes, or
  once it holds messages older than ``chunk_age`` s (checked on each write and by
  :meth:`BagWriter.flush_due`, which the recorder calls from a timer);
* a background thread fsyncs the file after a chunk, at most once per :data:`SYNC_PERIOD_S`,
  so a power cut loses about that much more, and no write waits for the fsync (one per second:
  a write to the page being written back still waits a little, benchmarks/results/
  design-choices.md);
* the summary, footer and metadata.yaml come on :meth:`BagWriter.close`.

:mod:`ha_lab.bag_read` reads such a bag whole, or, where the footer or metadata.yaml never came,
up to its last complete chunk. A failed write (a full disk) stops the writer at once: it raises
``OSError`` naming the MCAP file, now and on every later write, and what was written before
stays readable. Topic names in a bag are the resolved ones (``/ha/camera/image``, or
``/cell1/ha/...`` in a namespace).
"""
from __future__ import annotations

import atexit
import errno
import os
import struct
import threading
import time
import zlib
from collections.abc import Iterable
from pathlib import Path

from ha_msgs_py.errors import OperationError, UsageError
from ha_msgs_py.files import atomic_write_text

from .bag_format import (
    BAG_VERSION,
    TopicInfo,
    metadata_dict,
    metadata_yaml,
    msgdef,
    qos_dict,
    qos_yaml,
    serialized_metadata,
    type_hash,
)
from .bag_read import BagMessage, bag_counts, open_bag, read_bag

__all__ = ["BAG_VERSION", "BagMessage", "BagWriter", "bag_counts", "open_bag", "read_bag"]

#: a chunk closes at this many bytes (benchmarks/results/design-choices.md) ...
CHUNK_SIZE = 256 * 1024
#: ... or once its first message is this many seconds old
CHUNK_AGE_S = 1.0
#: the file is fsynced after a chunk, at most once per this many seconds
SYNC_PERIOD_S = 1.0

MAGIC = b"\x89MCAP0\r\n"
_OP_MESSAGE, _OP_CHUNK = 0x05, 0x06
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log, publish time
_CHUNK = struct.Struct("<BQQQQI")  # opcode, length, start, end, uncompressed size, CRC


def _record(record) -> bytes:
    from mcap.data_stream import RecordBuilder

    out = RecordBuilder()
    record.write(out)
    return out.end()


def _library() -> str:
    from mcap.writer import __version__

    return f"ha_lab.bag (mcap-python {__version__})"


class _Syncer:
    """fsyncs ``fd`` in a thread of its own when asked, at most once per ``period`` s (requests
    meanwhile coalesce into the next one); the first error is kept for the writer to raise."""

    def __init__(self, fd: int, period: float) -> None:
        self._fd, self._period = fd, period
        self._wake, self._stopping = threading.Event(), threading.Event()
        self.error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name="bag-fsync", daemon=True)
        self._thread.start()

    def request(self) -> None:
        self._wake.set()

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._stopping.is_set():
                return
            try:
                os.fsync(self._fd)
            except OSError as exc:
                self.error = exc
                return
            if self._stopping.wait(self._period):
                return

    def stop(self) -> None:
        self._stopping.set()
        self._wake.set()
        self._thread.join()


class BagWriter:
    """A new bag at ``path`` (which must not exist) holding ``topics``: (resolved name, ROS type
    such as ``sensor_msgs/msg/Image``, offered QoS profile) each. ``counts`` is per topic.

    A path that cannot be made (read-only, a symlink loop, a name too long) is a UsageError in
    one line; a full disk an OSError naming the file. Nothing is left behind either way."""

    def __init__(self, path: str | os.PathLike, topics: Iterable[tuple[str, str, object]], *,
                 chunk_size: int = CHUNK_SIZE, chunk_age: float = CHUNK_AGE_S) -> None:
        self.path = Path(path)
        self.file = self.path / f"{self.path.name}_0.mcap"
        self.chunk_size, self.chunk_age = int(chunk_size), float(chunk_age)
        self.topics = self._topics(topics)
        self.counts = {t.name: 0 for t in self.topics}
        #: messages on disk: in the chunks written so far
        self.saved = 0
        self.closed, self.error = False, None
        self._fd = -1
        self._make_dir()
        try:
            self._fd = os.open(self.file, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC,
                               0o644)
        except OSError as exc:
            self.path.rmdir()
            raise self._path_error(exc) from None
        try:
            self._start()
        except OSError as exc:  # a full disk already
            self._abandon(remove=True)
            raise self._path_error(exc) from None
        self._syncer = _Syncer(self._fd, SYNC_PERIOD_S)
        # a Ctrl-C before the owner could take the writer (a node's constructor) still finishes it
        atexit.register(self.close)

    def _topics(self, topics) -> list[TopicInfo]:
        out = []
        for name, msgtype, profile in topics:
            try:
                msgdef(msgtype)
                out.append(TopicInfo(name, msgtype, "cdr", [qos_dict(profile)],
                                     type_hash(msgtype)))
            except KeyError:
                raise OperationError(f"bag {self.path}: no message definition of {msgtype!r} "
                                     f"(topic {name})") from None
        if len({t.name for t in out}) != len(out):
            raise UsageError(f"bag {self.path}: a topic is named twice: {[t.name for t in out]}")
        return out

    def _path_error(self, exc: OSError) -> Exception:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return OSError(exc.errno, exc.strerror, str(exc.filename or self.file))
        where = f" ({exc.filename})" if exc.filename not in (None, str(self.path)) else ""
        return UsageError(f"bag {self.path}: cannot create it: {exc.strerror}{where}")

    def _make_dir(self) -> None:
        """Create the bag directory (and its parents)."""
        try:
            os.stat(self.path)  # a loop, a name too long or a file on the way says so here
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise self._path_error(exc) from None
        else:
            raise UsageError(f"bag {self.path} exists already; name a new directory")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.mkdir()
        except FileExistsError:
            raise UsageError(f"bag {self.path} exists already; name a new directory") from None
        except OSError as exc:
            raise self._path_error(exc) from None

    # ---- the MCAP file -----------------------------------------------------------------------
    def _start(self) -> None:
        from mcap.records import Channel, Header, Schema

        self._offset = 0
        self._schemas: dict[str, object] = {}
        self._channels: dict[str, object] = {}
        for t in self.topics:
            if t.type not in self._schemas:
                self._schemas[t.type] = Schema(id=len(self._schemas) + 1, name=t.type,
                                               encoding="ros2msg", data=msgdef(t.type).encode())
            self._channels[t.name] = Channel(
                id=len(self._channels) + 1, topic=t.name, message_encoding="cdr",
                schema_id=self._schemas[t.type].id,
                metadata={"offered_qos_profiles": qos_yaml(t.offered_qos_profiles),
                          "topic_type_hash": t.type_description_hash})
        self._ids = {name: c.id for name, c in self._channels.items()}
        self._metadata_indexes: list = []
        self._chunk_indexes: list = []
        self._chunk = bytearray()
        self._index: dict[int, list[tuple[int, int]]] = {}
        self._times: list[int] = []  # the open chunk's first and last receive times
        self._opened = 0.0
        self._span: tuple[int, int] | None = None  # the bag's first and last receive times
        self._write(MAGIC + _record(Header(profile="ros2", library=_library())))
        self._write_metadata()
        self._write(b"".join(_record(r) for r in [*self._schemas.values(),
                                                   *self._channels.values()]))

    def _write(self, *parts: bytes | bytearray) -> None:
        """Append ``parts`` to the file; a failure stops the writer (:meth:`_fail`)."""
        views = [memoryview(p) for p in parts if len(p)]
        while views:
            try:
                n = os.writev(self._fd, views)
            except OSError as exc:
                self._fail(exc)
            self._offset += n
            while views and n >= len(views[0]):
                n -= len(views[0])
                views.pop(0)
            if views:
                views[0] = views[0][n:]

    def _write_metadata(self) -> None:
        from mcap.records import Metadata, MetadataIndex

        info = metadata_dict([(self.file.name, *(self._span or (0, 0)),
                               sum(self.counts.values()))],
                             [t.counted(self.counts[t.name]) for t in self.topics])
        data = _record(Metadata(name="rosbag2",
                                 metadata={"serialized_metadata": serialized_metadata(info)}))
        self._metadata_indexes.append(MetadataIndex(offset=self._offset, length=len(data),
                                                    name="rosbag2"))
        self._write(data)

    def _fail(self, exc: OSError):
        self.error = OSError(exc.errno, exc.strerror, str(self.file))
        self._abandon()
        raise self.error from None

    def _abandon(self, remove: bool = False) -> None:
        """Stop writing: the file stays as it is (readable up to its last complete chunk)."""
        self.closed = True
        atexit.unregister(self.close)
        syncer = getattr(self, "_syncer", None)
        if syncer is not None:
            syncer.stop()
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        if remove:
            self.file.unlink(missing_ok=True)
            self.path.rmdir()

    def _check(self) -> None:
        if self.error is not None:
            raise self.error
        if self.closed:
            raise OperationError(f"bag {self.path} is closed")
        if self._syncer.error is not None:
            self._fail(self._syncer.error)

    # ---- messages and chunks -----------------------------------------------------------------
    def write(self, topic: str, data: bytes, t_ns: int, publish_ns: int | None = None) -> None:
        """One message's CDR bytes, received at ``t_ns`` (ns since the epoch; published at
        ``publish_ns``, default the same)."""
        self._check()
        channel = self._ids[topic]
        t_ns = int(t_ns)
        index = self._index.get(channel)
        if index is None:
            index = self._index[channel] = []
        index.append((t_ns, len(self._chunk)))
        self._chunk += _MESSAGE.pack(_OP_MESSAGE, 22 + len(data), channel, 0, t_ns,
                                     t_ns if publish_ns is None else int(publish_ns))
        self._chunk += data
        times = self._times
        if times:
            times[0], times[1] = min(times[0], t_ns), max(times[1], t_ns)
        else:
            times += [t_ns, t_ns]
            self._opened = time.monotonic()
        self.counts[topic] += 1
        if (len(self._chunk) >= self.chunk_size
                or time.monotonic() - self._opened >= self.chunk_age):
            self._close_chunk()

    def flush_due(self) -> None:
        """Close the open chunk if it is ``chunk_age`` s old (a recorder's timer calls this)."""
        if (not self.closed and self._times
                and time.monotonic() - self._opened >= self.chunk_age):
            self._check()
            self._close_chunk()

    def _close_chunk(self) -> None:
        from mcap.records import ChunkIndex, MessageIndex

        if not self._times:
            return
        start, end = self._times
        chunk, crc = self._chunk, zlib.crc32(self._chunk)
        header = _CHUNK.pack(_OP_CHUNK, 8 * 3 + 4 + 4 + 8 + len(chunk), start, end, len(chunk),
                             crc) + struct.pack("<IQ", 0, len(chunk))  # compression "", records
        chunk_at = self._offset
        indexes, offsets, at = [], {}, chunk_at + len(header) + len(chunk)
        for channel, records in self._index.items():
            data = _record(MessageIndex(channel_id=channel, records=records))
            offsets[channel] = at
            at += len(data)
            indexes.append(data)
        self._write(header, chunk, *indexes)
        self.saved += sum(len(r) for r in self._index.values())
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_at,
            chunk_length=len(header) + len(chunk), message_index_offsets=offsets,
            message_index_length=at - chunk_at - len(header) - len(chunk), compression="",
            compressed_size=len(chunk), uncompressed_size=len(chunk)))
        self._span = (min(start, self._span[0]), max(end, self._span[1])) if self._span else (
            start, end)
        self._chunk, self._index, self._times = bytearray(), {}, []
        self._syncer.request()

    # ---- the end -----------------------------------------------------------------------------
    def close(self) -> None:
        """Finish the MCAP file (its summary and footer) and write metadata.yaml (once; later
        calls do nothing, and after a failed write nothing more is written)."""
        if self.closed:
            return
        self._check()
        self._close_chunk()
        self._write_metadata()
        self._write(_record(self._data_end()))
        self._write(*self._summary())
        self._syncer.stop()
        try:
            os.fsync(self._fd)
        except OSError as exc:
            self._fail(exc)
        self._abandon()
        topics = [t.counted(self.counts[t.name]) for t in self.topics]
        info = metadata_dict([(self.file.name, *(self._span or (0, 0)),
                               sum(self.counts.values()))], topics)
        atomic_write_text(self.path / "metadata.yaml", metadata_yaml(info))

    @staticmethod
    def _data_end():
        from mcap.records import DataEnd

        return DataEnd(data_section_crc=0)

    def _summary(self) -> list[bytes]:
        """The summary section (schemas, channels, statistics, chunk and metadata indexes and
        their offsets, as libmcap groups them), the footer and the closing magic."""
        from mcap.opcode import Opcode
        from mcap.records import Footer, Statistics, SummaryOffset

        start, span = self._offset, self._span or (0, 0)
        stats = Statistics(
            message_count=sum(self.counts.values()), schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=span[0], message_end_time=span[1],
            channel_message_counts={self._ids[t]: n for t, n in self.counts.items() if n})
        groups = [(Opcode.SCHEMA, list(self._schemas.values())),
                  (Opcode.CHANNEL, list(self._channels.values())), (Opcode.STATISTICS, [stats]),
                  (Opcode.CHUNK_INDEX, self._chunk_indexes),
                  (Opcode.METADATA_INDEX, self._metadata_indexes)]
        body, offsets = b"", []
        for opcode, records in groups:
            if records:
                data = b"".join(_record(r) for r in records)
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=start + len(body),
                                             group_length=len(data)))
                body += data
        offsets_at = start + len(body)
        body += b"".join(_record(o) for o in offsets)
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, start, offsets_at)
        crc = zlib.crc32(footer_head, zlib.crc32(body))
        return [body, _record(Footer(summary_start=start, summary_offset_start=offsets_at,
                                     summary_crc=crc)), MAGIC]

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
