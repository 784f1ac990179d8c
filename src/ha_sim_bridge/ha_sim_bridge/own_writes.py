"""Which samples on a topic a node wrote itself, told apart by writer rather than by content.

The sim bridge both publishes the goal topic (the task's goal, and each external goal it adopts,
re-published latched) and subscribes to it (goals from anyone else). Its subscription also
receives its own writes, late ones too: by then another goal may run, so neither the stamp nor
the picture tells them apart from a new external goal (issue #40: two quick goals made the bridge
adopt its own re-publications for ever).

rclpy (Jazzy) hands a subscription callback each sample's message info but not the writer's
GID; it does give the writer's own sequence number (``publication_sequence_number``: 1, 2, ... per
publisher) and the time the writer stamped the sample (``source_timestamp``, the wall clock of
the writing process). :class:`OwnWrites` records, for every write through it, its sequence number
and the wall-clock window ``publish`` ran in; a received sample is its own when both match one
record. Another writer would have to write a sample of the same sequence number within the same
few microseconds. Where the middleware reports no sequence number (None), the window alone
decides. Plain Python: the publisher is any object with ``publish``.
"""
from __future__ import annotations

import time
from collections import deque

__all__ = ["OwnWrites"]


class OwnWrites:
    """The last ``keep`` writes of one publisher (module doc); write through :meth:`publish`."""

    def __init__(self, publisher, keep: int = 256) -> None:
        self._publisher = publisher
        self._count = 0  # writes so far: the writer's sequence number of the last one
        self._writes: deque[tuple[int, int, int]] = deque(maxlen=keep)  # (sequence, t0, t1)

    def publish(self, msg) -> None:
        """Publish ``msg`` and record the write."""
        before = time.time_ns()
        self._publisher.publish(msg)
        after = time.time_ns()
        self._count += 1
        self._writes.append((self._count, before, after))

    def is_own(self, info: dict) -> bool:
        """Whether the sample of message info ``info`` (rclpy's dict) is one of the recorded
        writes."""
        sequence, at = info.get("publication_sequence_number"), info.get("source_timestamp")
        if at is None:
            return False
        return any((sequence is None or sequence == n) and before <= at <= after
                   for n, before, after in reversed(self._writes))
