"""Which engine runs the units of work (:class:`ExecutorConfig`), apart from the engines so that
building the flags from it imports neither Ray nor submitit."""
from __future__ import annotations

from dataclasses import dataclass

from ha_msgs_py.fields import check_fields, described

__all__ = ["EXECUTORS", "EXECUTION", "SUBMITIT_CLUSTERS", "ExecutorConfig"]

#: the engines: a local process pool, a Ray cluster, a Slurm job array (submitit)
EXECUTORS = ("process", "ray", "slurm")
#: submitit's backends: sbatch, subprocesses of this machine, this process (for debugging)
SUBMITIT_CLUSTERS = ("slurm", "local", "debug")
#: the ``--help`` group of the executor's flags
EXECUTION = "execution (docs/CLUSTER.md)"


@dataclass(frozen=True)
class ExecutorConfig:
    """Where the units run; what they compute does not depend on it (nor on ``--workers``)."""

    executor: str = described(
        EXECUTORS[0], "process: a local process pool; ray: tasks on a Ray cluster (pip install "
                      "'src/ha_lab[ray]'); slurm: a Slurm job array through submitit (pip "
                      "install 'src/ha_lab[slurm]')", choices=EXECUTORS, group=EXECUTION)
    ray_address: str | None = described(
        None, "ray: the cluster to join (HOST:PORT of its head; default $RAY_ADDRESS; neither: a "
              "local Ray instance of --workers CPUs starts and stops with the command)",
        group=EXECUTION)
    cpus_per_worker: int = described(
        1, "CPUs and torch threads of each unit, on every executor (Ray's num_cpus, Slurm's "
           "--cpus-per-task); dSLATE's floats depend on the thread count, so results match "
           "across executors and --workers at one value of it", range=(1, 1024),
        group=EXECUTION, aliases=("--slurm-cpus",))
    slurm_partition: str | None = described(
        None, "slurm: the partition (default: the cluster's)", group=EXECUTION)
    slurm_time: int = described(60, "slurm: each array task's time limit in minutes",
                                range=(1, 60 * 24 * 30), group=EXECUTION)
    slurm_cluster: str = described(
        SUBMITIT_CLUSTERS[0], "slurm: submitit's backend: slurm (sbatch), local (subprocesses of "
                              "this machine) or debug (this process)", choices=SUBMITIT_CLUSTERS,
        group=EXECUTION)
    slurm_folder: str = described(
        "slurm-logs", "slurm: submitit's folder of job files and logs (on a file system the "
                      "nodes share)", group=EXECUTION)

    def __post_init__(self) -> None:
        check_fields(self)
