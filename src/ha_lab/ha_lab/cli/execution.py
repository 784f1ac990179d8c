"""The executor flags that ``ha eval``, ``ha sweep``, ``ha data generate`` and ``ha graph build``
share (:class:`ha_lab.executors.ExecutorConfig`'s fields), and the executor they make."""
from __future__ import annotations

import os

from ha_msgs_py.fields import add_flags, bounded_int, flag_values

from ..executors.config import EXECUTION, ExecutorConfig

__all__ = ["add_executor_flags", "executor_from", "unit_store"]


def add_executor_flags(parser, workers: int | None = None) -> None:
    """The ``execution`` group: ``--executor``, ``--ray-address``, the Slurm options, and with
    ``workers`` a ``--workers`` flag of that default (``ha eval`` has its own, EvalConfig's)."""
    group = parser.add_argument_group(EXECUTION)
    add_flags(parser, ExecutorConfig, groups={EXECUTION: group}, defaults=True)
    if workers is not None:
        group.add_argument("--workers", type=bounded_int(1, 1024), default=workers,
                           help="units run at once (process: worker processes, 1 in-process; "
                                "ray: tasks in flight; slurm: the array's parallelism)")


def executor_from(args, workers: int):
    """The executor of the flags; ``--ray-address`` unset falls back to ``$RAY_ADDRESS``."""
    from ..executors import make_executor

    values = flag_values(args, ExecutorConfig)
    values["ray_address"] = values["ray_address"] or os.environ.get("RAY_ADDRESS") or None
    return make_executor(ExecutorConfig(**values), workers)


def unit_store(out) -> str:
    """Where a command writing into ``out`` keeps its finished units until it is done."""
    return os.path.join(out, ".units")
