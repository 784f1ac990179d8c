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
    """``workers`` spawned processes of this machine, each unit with ``threads`` torch threads;
    a pool whose worker died is replaced before the next :meth:`map` (its units come back as
    failed, and are retried)."""

    name = "process"

    def __init__(self, workers: int, threads: int = 1) -> None:
        self.workers, self.threads = workers, threads
        self._pool = None

    def map(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, Outcome]]:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"))
        futures = {self._pool.submit(call_unit, fn, item, self.threads): i
                   for i, item in enumerate(items)}
        try:
            for future in as_completed(futures):
                try:
                    yield futures[future], future.result()
                except BrokenProcessPool as exc:
                    self.close()
                    yield futures[future], Outcome.lost(exc, "a process-pool worker (died)")
        finally:
            for future in futures:
                future.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def process_executor(workers: int, threads: int = 1) -> InProcess | ProcessPool:
    """One worker: this process; more: a pool of spawned processes."""
    return InProcess(threads) if workers <= 1 else ProcessPool(workers, threads)
