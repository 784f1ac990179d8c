"""The ``ray`` executor: each unit a Ray task of ``cpus_per_worker`` CPUs, ``workers`` in flight.

It joins the cluster at ``address`` (``ray start --head`` printed it; the CLI takes it from
``--ray-address`` or ``$RAY_ADDRESS``), or starts a local Ray instance of ``workers x
cpus_per_worker`` CPUs that stops with :meth:`close`. A Ray worker process keeps what a unit
loaded (a method, an env, dSLATE) for the next unit of the same job, as a pool worker does.
Every node must hold the same checkout and venv at the same path (docs/CLUSTER.md).
"""
from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

from ha_msgs_py.errors import OperationError

from .units import Outcome, call_unit, import_extra

__all__ = ["RayExecutor"]


class RayExecutor:
    name = "ray"

    def __init__(self, workers: int, cpus_per_worker: int = 1, address: str | None = None,
                 ) -> None:
        self.ray = import_extra("ray", "ray", "Ray")
        self.workers, self.threads, self.address = workers, cpus_per_worker, address
        self._owned = False
        self._remote = None

    def _start(self):
        ray = self.ray
        if not ray.is_initialized():
            # "local": a new instance, never a cluster that `ray start` left on this machine
            kw = ({"address": self.address} if self.address else
                  {"address": "local", "num_cpus": self.workers * self.threads,
                   "include_dashboard": False})
            try:
                ray.init(log_to_driver=False, logging_level="ERROR", **kw)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                where = f"the Ray cluster at {self.address}" if self.address else "local Ray"
                raise OperationError(f"cannot start or join {where}: "
                                     f"{str(exc).strip().splitlines()[-1]}") from None
            self._owned = True
        if self._remote is None:
            # no retries by Ray: run_units retries a failed unit once, on any executor
            self._remote = ray.remote(num_cpus=self.threads, max_retries=0)(call_unit)
        return self._remote

    def map(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, Outcome]]:
        remote = self._start()
        ray = self.ray
        fn_ref = ray.put(fn)  # the job's shared part travels once
        queue = iter(enumerate(items))
        pending: dict = {}

        def submit() -> None:
            for i, item in queue:
                pending[remote.remote(fn_ref, item, self.threads)] = i
                return

        for _ in range(self.workers):
            submit()
        try:
            while pending:
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                i = pending.pop(ref)
                try:
                    out = ray.get(ref)
                except Exception as exc:  # the task's worker or node went away
                    out = Outcome.lost(exc, f"ray task {ref.task_id().hex()[:12]}")
                submit()
                yield i, out
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        if self._owned and self.ray.is_initialized():
            self.ray.shutdown()
        self._owned, self._remote = False, None
