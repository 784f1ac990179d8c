"""``scripts/run_stack.py``: the stack runner (:mod:`.stack`) for whole episodes at one object
count, with every :class:`.stack.StackConfig` field as a flag (``ha demo`` runs it at several
counts).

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

from ha_msgs_py.envs import DEFAULT_ENV, ENV_NAMES

__all__ = ["add_common_arguments", "build_parser", "main"]


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """The flags ``run_stack.py`` and ``ha demo`` share, with :class:`.stack.StackConfig`'s
    defaults (this module imports the stack, and with it rclpy, only to run it, so that ``ha
    --help`` stays fast)."""
    p.add_argument("--env", default=DEFAULT_ENV, help=" | ".join(ENV_NAMES))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint", default="", help="dSLATE checkpoint (default: the shipped one)")
    p.add_argument("--graph", default="",
                   help="transition graph directory (default: the shipped one)")
    p.add_argument("--in-process", action="store_true",
                   help="all nodes in this process, one executor")


def build_parser() -> argparse.ArgumentParser:
    from .stack import StackConfig

    d = StackConfig()
    p = argparse.ArgumentParser(prog="run_stack.py", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_common_arguments(p)
    p.add_argument("--objects", type=int, default=d.objects)
    p.add_argument("--setting", choices=("complete", "partial"), default=d.setting)
    p.add_argument("--episodes", type=int, default=d.episodes)
    p.add_argument("--entities", choices=("oracle", "dslate"), default=d.entities)
    p.add_argument("--preset", choices=("paper", "extended"), default=d.preset,
                   help="Alg. 2's choices")
    p.add_argument("--image-size", type=int, default=d.image_size)
    p.add_argument("--horizon-factor", type=float, default=d.horizon_factor)
    p.add_argument("--num-slots", type=int, default=d.num_slots, help="0 = objects + 1")
    p.add_argument("--episode-timeout", type=float, default=d.episode_timeout)
    p.add_argument("--log-dir", default=d.log_dir, help="node logs (separate processes)")
    p.add_argument("--gif", default=None,
                   help="write observation | goal frames of all episodes here")
    p.add_argument("--verbose", action="store_true",
                   help="--in-process: show the nodes' INFO logs")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from .stack import StackConfig, run_stack

    try:
        cfg = StackConfig(env=args.env, objects=args.objects, setting=args.setting,
                          episodes=args.episodes,
                          seed=args.seed, entities=args.entities, checkpoint=args.checkpoint,
                          graph=args.graph, preset=args.preset,
                          image_size=args.image_size, horizon_factor=args.horizon_factor,
                          num_slots=args.num_slots, in_process=args.in_process,
                          episode_timeout=args.episode_timeout, log_dir=args.log_dir,
                          verbose=args.verbose)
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
