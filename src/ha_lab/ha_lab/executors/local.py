"""The ``process`` executor: units in this process (one worker) or in a pool of spawned worker
processes of this machine (``concurrent.futures``, which notices a worker that died)."""
from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

from .units import Outcome, call_unit

__all__ = ["InProcess", "ProcessPool", "process_executor"]


class InProcess:
    """Units one after another in this process, each with ``threads`` torch threads."""

    name = "process"
    workers = 1

    def __init__(self, threads: int = 1) -> None:
        self.threads = threads

    def map(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, Outcome]]:
        for i, item in enumerate(items):
            yield i, call_unit(fn, item, self.threads)

    def close(self) -> None:
        pass


class ProcessPool:
    """``workers`` spawned processes of this machine, each unit with ``threads`` torch threads.

    Each worker is a one-process pool of its own, given one unit at a time: a unit that kills its
    worker comes back lost alone, and only that worker is replaced. (In one shared pool a death
    broke every unit in flight or queued; when a retry met the culprit again, an innocent unit
    still running beside it was named as the one that failed twice: issue 40, a loaded run.)"""

    name = "process"

    def __init__(self, workers: int, threads: int = 1) -> None:
        self.workers, self.threads = workers, threads
        self._pools: list = []

    def _new_pool(self):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"))

    def map(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, Outcome]]:
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        while len(self._pools) < min(self.workers, len(items)):
            self._pools.append(self._new_pool())
        waiting = iter(enumerate(items))
        running: dict = {}  # future -> (item index, worker slot)

        def feed(slot: int) -> None:
            unit = next(waiting, None)
            if unit is not None:
                i, item = unit
                running[self._pools[slot].submit(call_unit, fn, item, self.threads)] = (i, slot)

        try:
            for slot in range(len(self._pools)):
                feed(slot)
            while running:
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in finished:
                    i, slot = running.pop(future)
                    try:
                        out = future.result()
                    except BrokenProcessPool as exc:  # this unit's worker died: it alone
                        self._pools[slot].shutdown(wait=True)
                        self._pools[slot] = self._new_pool()
                        out = Outcome.lost(exc, "a process-pool worker (died)")
                    yield i, out
                    feed(slot)
        finally:
            for future in running:
                future.cancel()

    def close(self) -> None:
        for pool in self._pools:
            pool.shutdown(wait=True, cancel_futures=True)
        self._pools = []


def process_executor(workers: int, threads: int = 1) -> InProcess | ProcessPool:
    """One worker: this process; more: a pool of spawned processes."""
    return InProcess(threads) if workers <= 1 else ProcessPool(workers, threads)
