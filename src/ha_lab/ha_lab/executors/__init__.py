"""One seam for where independent, seeded units of work run: ``--executor process|ray|slurm``.

``ha eval`` (and ``ha sweep``) run (method, count, seed, episode range) units, ``ha data
generate`` shards and ``ha graph build`` the dSLATE encoding of episode chunks. Each unit is
seeded from its own index, so results rows, shards and graphs are byte-identical whatever runs
them and however many workers (provenance aside: wall time, workers, CPU seconds, executor,
commit and command). ``process`` (the default) needs nothing beyond the base install; ``ray`` and
``slurm`` are the extras ``pip install 'src/ha_lab[ray]'`` and ``'src/ha_lab[slurm]'``, imported
only when asked for. :mod:`.units` runs units on any executor (progress, one retry, failures
named), :mod:`.store` keeps finished units for a resumed run. docs/CLUSTER.md shows the set-up.
"""
from __future__ import annotations

from .config import EXECUTION, EXECUTORS, ExecutorConfig
from .units import Executor, Outcome, UnitFailed, run_units

__all__ = ["EXECUTION", "EXECUTORS", "ExecutorConfig", "Executor", "Outcome", "UnitFailed",
           "make_executor", "run_units"]


def make_executor(config: ExecutorConfig, workers: int) -> Executor:
    """The executor ``config`` names, running ``workers`` units at once (the missing extra named
    in one line)."""
    if config.executor == "ray":
        from .ray_cluster import RayExecutor

        return RayExecutor(workers, config.cpus_per_worker, config.ray_address)
    if config.executor == "slurm":
        from .slurm import SlurmExecutor

        return SlurmExecutor(workers, config.cpus_per_worker, config.slurm_partition,
                             config.slurm_time, config.slurm_cluster, config.slurm_folder)
    from .local import process_executor

    return process_executor(workers, config.cpus_per_worker)
