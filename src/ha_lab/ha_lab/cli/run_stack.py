"""``scripts/run_stack.py``: the stack runner (:mod:`.stack`) for whole episodes at one object
count, with every :class:`.stack_config.StackConfig` field as a flag (``ha demo`` runs it at
several counts).

    .venv/bin/python scripts/run_stack.py --objects 5 --episodes 3 [--entities dslate]
        [--in-process] [--gif out/stack.gif]

By default each node is a separate process in one process group (logs under --log-dir); SIGINT or
SIGTERM stops them all cleanly. ``--in-process`` builds every node in this process on one
executor. Prints the fractional success of every episode. ``--entities oracle`` (the default)
feeds the planner ground-truth slot states from the sim bridge; ``dslate`` runs dSLATE.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import fields

from ha_msgs_py.fields import add_flags, doc_summary, flag_values

from .stack_config import StackConfig

__all__ = ["add_common_arguments", "build_parser", "main"]


#: the StackConfig fields ``ha demo`` shares with ``run_stack.py`` (it sets the others per run)
COMMON = ("env", "seed", "checkpoint", "graph", "in_process")


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """The flags ``run_stack.py`` and ``ha demo`` share, from :class:`.stack_config.StackConfig`
    (which imports no rclpy, so ``ha --help`` stays fast)."""
    add_flags(p, StackConfig, defaults=True,
              skip=tuple(f.name for f in fields(StackConfig) if f.name not in COMMON))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="run_stack.py", description=doc_summary(__doc__),
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_flags(p, StackConfig, defaults=True)
    p.add_argument("--gif", default=None,
                   help="write observation | goal frames of all episodes here")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from .stack import run_stack

    try:
        cfg = StackConfig(**flag_values(args, StackConfig))
        results = run_stack(cfg, gif=args.gif)
    except KeyboardInterrupt:
        print("run_stack: interrupted; nodes stopped", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"run_stack: error: {exc}", file=sys.stderr)
        return 2
    mean = sum(r.fractional_success for r in results) / len(results)
    print(f"mean fractional success over {len(results)} episodes: {mean:.2f}")
    return 0
