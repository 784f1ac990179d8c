"""``ha demo``: the full ROS 2 stack, a few episodes at 4 and at 7 objects (block-rearrange by
default).

Runs what ``scripts/run_stack.py`` runs (:mod:`.stack`: sim bridge, perception, planner as
separate processes by default) with the shipped dSLATE checkpoint and transition graph of
``--env``. Where either is missing it says so and runs with oracle entities (ground-truth slot
states from the sim bridge, no perception) on the shipped oracle graph. Prints each episode's
fractional success and where the GIFs went. ``--record DIR`` also records every topic of
each object count's run into a rosbag2 bag (MCAP) ``DIR/<env>-<n>-objects`` (``ha_lab.recorder``),
which ``ros2 bag info``, ``ros2 bag play``, Foxglove and ``ha replay`` open.
"""
from __future__ import annotations

import argparse
import os

from ha_msgs_py.fields import bounded_int
from ha_msgs_py.vocabulary import ENTITY_SOURCES

from .run_stack import add_common_arguments


def register(subparsers) -> None:
    p = subparsers.add_parser("demo", help="run the full ROS 2 stack for a few episodes (GIFs of "
                                           "observation | goal)",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_common_arguments(p)
    p.add_argument("--entities", choices=("auto",) + ENTITY_SOURCES, default="auto",
                   help="auto: dslate when the checkpoint and graph are shipped, else oracle")
    p.add_argument("--objects", type=bounded_int(1, 64), nargs="+", default=[4, 7])
    p.add_argument("--episodes", type=bounded_int(1, 10**6), default=3, help="per object count")
    p.add_argument("--out", default="out/demo", help="GIFs and node logs")
    p.add_argument("--record", metavar="DIR", default="",
                   help="record each run's topics into a bag DIR/<env>-<n>-objects (rosbag2, "
                        "MCAP)")
    p.set_defaults(func=_run)


def _entities(args) -> str:
    if args.entities != "auto":
        return args.entities
    from ha_perception.api import default_checkpoint
    from ha_planner.shipped import default_graph_dir

    ckpt = args.checkpoint or default_checkpoint(args.env)
    graph = args.graph or default_graph_dir(args.env, "dslate")
    missing = [str(p) for p in (ckpt, graph) if not os.path.exists(p)]
    if not missing:
        return "dslate"
    print(f"ha demo: no dSLATE checkpoint and graph for {args.env} yet (missing: "
          f"{', '.join(missing)}): "
          "running with ORACLE entities (ground-truth slot states from the simulator), not "
          "learned perception")
    return "oracle"


def _run(args) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # before rclpy is imported
    from ha_planner.shipped import default_graph_dir

    from .stack import run_stack, scored_mean
    from .stack_config import StackConfig

    entities = _entities(args)
    # --graph is the graph of the entities asked for; an automatic oracle fallback uses the oracle
    # one
    fell_back = args.entities == "auto" and entities == "oracle"
    graph = str(default_graph_dir(args.env,
                                  entities)) if fell_back or not args.graph else args.graph
    if not os.path.isdir(graph):
        raise OSError(f"no transition graph at {graph}; build one (ha graph build) or pass "
                      f"--graph")
    summary = []
    for n in args.objects:
        cfg = StackConfig.of(env=args.env, objects=n, episodes=args.episodes, seed=args.seed,
                             entities=entities, checkpoint=args.checkpoint, graph=graph,
                             in_process=args.in_process,
                             log_dir=os.path.join(args.out, f"logs-{n}"),
                             record=os.path.join(args.record, f"{args.env}-{n}-objects")
                             if args.record else "")
        gif = os.path.join(args.out, f"{args.env}-{n}-objects-{entities}.gif")
        summary.append((n, run_stack(cfg, gif=gif)))
    for n, results in summary:
        mean, note = scored_mean(results, args.episodes)
        said = ("no episode scored (each was superseded before its first status came)"
                if mean is None else
                f"mean fractional success {mean:.2f} over {len(results)} episodes{note}")
        print(f"{args.env}, {n} objects, {entities} entities: {said}")
    return 0
