"""The perception node's hand-off between its subscription callbacks and its one worker thread,
without ROS: a depth-1 mailbox per stream, the newest goal image, and the stamp rule.

A newer item replaces an unprocessed one on its stream (which counts as dropped); the worker
takes whatever waits, the goal and the camera frame together, goal first (a new task's
constraints matter more than one frame). An item with the stamp of the last one encoded on its
stream (a re-publication of the same observation) is skipped; any other stamp is encoded, so an
item stamped in the future cannot silence the ones after it. A new model or configuration forgets
the stamps and queues the newest goal and camera frame again (their slot states came from the
previous one, or they were refused by it); a batch taken before that restart, still being encoded
under the old configuration, records nothing, so the frames queued again are not skipped as
repeats of it.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

__all__ = ["STREAMS", "Mailbox"]

STREAMS = ("goal", "camera")


class Mailbox:
    """Depth-1 mailboxes for ``STREAMS`` (module doc); items are (message, receive time) pairs."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._waiting: dict[str, tuple[Any, float] | None] = {k: None for k in STREAMS}
        self._last = {k: -1 for k in STREAMS}  # newest stamp encoded, per stream
        self._stopping = False
        self.dropped = 0  #: items replaced before they were taken
        self.goal: Any = None  #: the newest goal message (queued again for a new model)
        self._newest: dict[str, Any] = {k: None for k in STREAMS}  # newest message per stream
        self._generation = 0  # restarts so far
        self._taken_in = 0  # the generation the worker's batch was taken in

    def put(self, stream: str, msg: Any, received: float) -> None:
        """A new ``msg`` on ``stream``, received at ``received`` (monotonic seconds)."""
        with self._cond:
            if self._waiting[stream] is not None:
                self.dropped += 1
            self._waiting[stream] = (msg, received)
            self._newest[stream] = msg
            if stream == "goal":
                self.goal = msg
            self._cond.notify()

    def waiting(self, stream: str) -> tuple[Any, float] | None:
        """The (message, receive time) waiting on ``stream``, if any."""
        with self._cond:
            return self._waiting[stream]

    def take(self, block: bool = True) -> list[tuple[str, Any, float]] | None:
        """Everything waiting, as (stream, message, receive time) in ``STREAMS`` order, and the
        mailboxes emptied; blocks until something waits (unless ``block``); None once stopped."""
        with self._cond:
            if block:
                self._cond.wait_for(lambda: self._stopping or any(self._waiting.values()))
            if self._stopping:
                return None
            batch = [(k, *self._waiting[k]) for k in STREAMS if self._waiting[k] is not None]
            self._waiting = {k: None for k in STREAMS}
            self._taken_in = self._generation
            return batch

    def stop(self) -> None:
        """Wake the worker; every later :meth:`take` returns None."""
        with self._cond:
            self._stopping = True
            self._cond.notify()

    def newest(self, stream: str) -> Any:
        """The newest message put on ``stream`` (None: none yet)."""
        with self._cond:
            return self._newest[stream]

    def restart(self) -> None:
        """A new model or configuration: forget the stamps encoded; queue the newest goal and
        camera frame again unless a newer one waits."""
        with self._cond:
            self._generation += 1
            self._last = {k: -1 for k in STREAMS}
            for stream in STREAMS:
                msg = self._newest[stream]
                if msg is not None and self._waiting[stream] is None:
                    self._waiting[stream] = (msg, time.monotonic())
                    self._cond.notify()

    def forget(self, stale: Callable[[Any], bool]) -> None:
        """Drop every message for which ``stale(message)`` holds (waiting or newest: the frames of
        a task before, which a new configuration would refuse, or encode to no purpose)."""
        with self._cond:
            for stream in STREAMS:
                if self._newest[stream] is not None and stale(self._newest[stream]):
                    self._newest[stream] = None
                if self._waiting[stream] is not None and stale(self._waiting[stream][0]):
                    self._waiting[stream] = None
            if self.goal is not None and stale(self.goal):
                self.goal = None

    def last_stamp(self, stream: str) -> int:
        """The stamp last encoded on ``stream`` (-1: none since the model was loaded)."""
        return self._last[stream]

    def is_repeat(self, stream: str, stamp: int) -> bool:
        """Whether ``stamp`` is the one last encoded on ``stream`` (skip it)."""
        return stamp == self._last[stream]

    def went_back(self, stream: str, stamp: int) -> bool:
        """Whether ``stamp`` is older than the one last encoded (encoded anyway, but logged)."""
        return stamp < self._last[stream]

    def encoded(self, stream: str, stamp: int) -> None:
        """Record that the item stamped ``stamp`` on ``stream`` was encoded and published (not if
        a restart came after its batch was taken: it was encoded under the old configuration)."""
        with self._cond:
            if self._taken_in == self._generation:
                self._last[stream] = stamp

