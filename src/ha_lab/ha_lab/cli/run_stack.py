"""``scripts/run_stack.py``: the stack runner (:mod:`.stack`) for whole episodes at one object
count, with the flags of a :class:`.stack_config.StackConfig` (its nodes' settings and the run's
own fields; ``ha demo`` runs it at several counts).

    .venv/bin/python scripts/run_stack.py --objects 5 --episodes 3 [--entities dslate]
        [--in-process] [--gif out/stack.gif]

By default each node is a separate process in one process group (logs under --log-dir); SIGINT or
SIGTERM stops them all cleanly. ``--in-process`` builds every node in this process on one
executor. Prints the fractional success of every episode. ``--entities oracle`` (the default)
feeds the planner ground-truth slot states from the sim bridge; ``dslate`` runs dSLATE. The image
size is the env's own unless ``--image-size`` says otherwise. A refusal of the planner (slot
states that do not fit its graph) stops the run with one line naming it.
"""
from __future__ import annotations

import argparse
import sys

from ha_msgs_py.fields import doc_summary

from .stack_config import StackConfig, add_stack_flags, stack_flag_values

__all__ = ["add_common_arguments", "build_parser", "main"]


#: the StackConfig fields ``ha demo`` shares with ``run_stack.py`` (it sets the others per run)
COMMON = ("env", "seed", "checkpoint", "graph", "in_process")


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """The flags ``run_stack.py`` and ``ha demo`` share, from :class:`.stack_config.StackConfig`
    (which imports no rclpy, so ``ha --help`` stays fast)."""
    add_stack_flags(p, only=COMMON)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="run_stack.py", description=doc_summary(__doc__),
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_stack_flags(p)
    p.add_argument("--gif", default=None,
                   help="write observation | goal frames of all episodes here")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from .stack import mean_line, run_stack

    try:
        cfg = StackConfig.of(**stack_flag_values(args))
        results = run_stack(cfg, gif=args.gif)
    except KeyboardInterrupt:
        print("run_stack: interrupted; nodes stopped", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"run_stack: error: {exc}", file=sys.stderr)
        return 2
    print(mean_line(results, args.episodes))
    return 0
