"""Units of work and the one loop that runs them on any executor: progress, one retry, failure.

A **unit** is a picklable item that ``fn(item)`` turns into a JSON-able or bytes value in a
worker; it is seeded from its own index (an eval unit is (method, count, seed, episode range), a
data unit a shard), so its value does not depend on where, when or next to what it runs.
:func:`call_unit` runs one in a worker and catches what it raises; :func:`run_units` is the
driver: a tqdm bar over finished units, each failed unit run once more, and then
:class:`UnitFailed` naming the unit, the worker and the worker's last error line. An intended
error (:class:`~ha_msgs_py.errors.HAError`: bad input that a rerun cannot fix) is raised as it is,
at once. The caller writes a unit's value only when it arrives, so nothing is written for a
failed one.
"""
from __future__ import annotations

import os
import socket
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from ha_msgs_py.errors import HAError, OperationError

__all__ = ["Executor", "Outcome", "UnitFailed", "call_unit", "run_units", "set_threads",
           "import_extra", "worker_name"]


class UnitFailed(OperationError):
    """A unit failed on its worker twice (its name, the worker and the last error line)."""


@dataclass(frozen=True)
class Outcome:
    """What one unit gave: its ``value``, or the ``error`` line (and, for an intended error, the
    exception itself, raised again by the driver)."""

    ok: bool
    value: Any = None
    worker: str = ""
    error: str = ""
    intended: BaseException | None = None
    seconds: float = 0.0

    @classmethod
    def lost(cls, exc: BaseException, worker: str) -> Outcome:
        """A unit whose worker went away (a killed process, a lost node, a failed job)."""
        return cls(False, worker=worker, error=last_line(exc))


class Executor(Protocol):
    """Runs ``call_unit(fn, item, threads)`` for each item, at most ``workers`` at once."""

    name: str
    workers: int
    threads: int  # torch / OpenMP threads of each unit (the same on every executor)

    def map(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, Outcome]]:
        """(index into ``items``, its Outcome) in the order units finish."""
        ...

    def close(self) -> None: ...


def import_extra(module: str, executor: str, name: str):
    """``module`` of ha_lab's extra ``executor`` (``ray``, ``slurm``), or one line saying what to
    install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise OperationError(f"--executor {executor} needs {name}: pip install "
                             f"'src/ha_lab[{executor}]' (or pip install {module})") from None


def last_line(exc: BaseException) -> str:
    """``Type: message`` of an exception, its last line only."""
    text = "".join(traceback.format_exception_only(type(exc), exc)).strip()
    return text.splitlines()[-1] if text else type(exc).__name__


def worker_name() -> str:
    """This worker: host and process id, with the Ray node or Slurm job where there is one."""
    name = f"{socket.gethostname()}:{os.getpid()}"
    if "SLURM_JOB_ID" in os.environ:
        name += f" (slurm job {os.environ['SLURM_JOB_ID']})"
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        name += f" (ray node {ray.get_runtime_context().get_node_id()[:8]})"
    return name


def set_threads(n: int) -> int:
    """Run torch (and OpenMP) with ``n`` threads in this process; returns ``n``.

    Every executor runs each unit with the same ``n`` (``--cpus-per-worker``), because torch
    splits its float sums by thread: dSLATE's entities differ in their last bits between one
    thread and two, and so would rows and graphs between executors or worker counts.
    """
    os.environ["OMP_NUM_THREADS"] = str(n)  # read by torch when it is first imported here
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)
    return n


def call_unit(fn: Callable, item, threads: int) -> Outcome:
    """Run one unit in this worker, with ``threads`` threads; what it raises becomes the
    Outcome's error line."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    set_threads(threads)
    start = time.perf_counter()
    try:
        value = fn(item)
    except HAError as exc:
        return Outcome(False, worker=worker_name(), error=last_line(exc), intended=exc)
    except Exception as exc:  # a worker's failure: the driver retries the unit once
        return Outcome(False, worker=worker_name(), error=last_line(exc))
    return Outcome(True, value, worker_name(), seconds=time.perf_counter() - start)


def run_units(executor: Executor, fn: Callable, items: Sequence, names: Sequence[str], *,
              desc: str, progress: bool = True, done: int = 0) -> Iterator[tuple[int, Any]]:
    """Run ``fn`` on every item through ``executor``; yields (index, value) as units finish.

    A tqdm bar counts finished units (``done`` of them finished before, by an earlier run). A
    unit that fails is run once more after the others; one that fails again raises
    :class:`UnitFailed` once every other unit has finished (and been yielded, so kept).
    """
    from tqdm import tqdm

    if not items:  # nothing left (a finished run): start no worker or cluster
        return
    todo = list(range(len(items)))
    failed: dict[int, Outcome] = {}
    with tqdm(total=len(items) + done, initial=done, desc=desc, unit="unit",
              disable=not progress) as bar:
        for attempt in (1, 2):
            failed = {}
            for j, out in executor.map(fn, [items[i] for i in todo]):
                if out.intended is not None:
                    raise out.intended
                if out.ok:
                    bar.update(1)
                    yield todo[j], out.value
                else:
                    failed[todo[j]] = out
            todo = sorted(failed)
            if not todo:
                return
            if attempt == 1:
                bar.write(f"{len(todo)} unit(s) failed, running them once more; first "
                          f"{names[todo[0]]} on {failed[todo[0]].worker}: "
                          f"{failed[todo[0]].error}")
    first = failed[todo[0]]
    more = f" ({len(todo) - 1} more failed too)" if len(todo) > 1 else ""
    raise UnitFailed(f"unit {names[todo[0]]} failed twice on the {executor.name} executor{more}; "
                     f"last on worker {first.worker}: {first.error}")
