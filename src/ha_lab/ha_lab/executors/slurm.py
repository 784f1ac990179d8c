"""The ``slurm`` executor: the units as one Slurm job array through submitit (``map_array``), at
most ``workers`` array tasks running at once (``slurm_array_parallelism``), each with the
partition, time limit and CPUs asked for.

submitit's ``local`` backend runs each unit as a subprocess of this machine (``workers`` at
once) and ``debug`` in this process: the same code path without a cluster, for tests and for
checking a job before it queues. Job files and logs go to ``folder``; every node must see it,
and the same checkout and venv at the same path (docs/CLUSTER.md).
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from .units import Outcome, call_unit, import_extra

__all__ = ["SlurmExecutor"]


class SlurmExecutor:
    name = "slurm"

    def __init__(self, workers: int, cpus_per_worker: int = 1, partition: str | None = None,
                 time_min: int = 60, cluster: str = "slurm", folder: str = "slurm-logs",
                 poll_s: float | None = None) -> None:
        submitit = import_extra("submitit", "slurm", "submitit")
        self.workers, self.threads, self.cluster = workers, cpus_per_worker, cluster
        self.poll_s = poll_s if poll_s is not None else (5.0 if cluster == "slurm" else 0.2)
        #: submit one job array (Slurm runs ``workers`` of its tasks at a time); else keep
        #: ``workers`` single jobs running (submitit's local jobs would all start at once)
        self.array = cluster == "slurm"
        self._executor = submitit.AutoExecutor(folder=str(Path(folder) / "%j"), cluster=cluster)
        params = {"timeout_min": time_min, "cpus_per_task": cpus_per_worker, "name": "ha",
                  "slurm_array_parallelism": workers}
        if partition:
            params["slurm_partition"] = partition
        self._executor.update_parameters(**params)

    def map(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, Outcome]]:
        if self.array:
            jobs = self._executor.map_array(call_unit, [fn] * len(items), list(items),
                                            [self.threads] * len(items))
            pending = dict(enumerate(jobs))
            queue = iter(())
        else:
            pending, queue = {}, iter(enumerate(items))
        try:
            yield from self._collect(fn, pending, queue)
        finally:
            for job in pending.values():
                job.cancel(check=False)

    def _collect(self, fn, pending: dict, queue) -> Iterator[tuple[int, Outcome]]:
        def submit() -> None:
            for i, item in queue:
                pending[i] = self._executor.submit(call_unit, fn, item, self.threads)
                return

        for _ in range(self.workers - len(pending)):
            submit()
        while pending:
            done = [i for i, job in pending.items() if self.cluster == "debug" or job.done()]
            if not done:
                time.sleep(self.poll_s)
                continue
            for i in done:
                job = pending.pop(i)
                try:
                    out = job.result()
                except Exception as exc:  # the job failed outside the unit (killed, timed out)
                    out = Outcome.lost(exc, f"slurm job {job.job_id}")
                submit()
                yield i, out

    def close(self) -> None:
        pass
