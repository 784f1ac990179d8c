"""``ha``: the one command-line entry point, with one subcommand per job.

Every package's subcommands live in ``<package>/cli/<command>.py``; each module exposes
``register(subparsers)`` and keeps
heavy imports (torch, pybullet, mujoco) inside its ``run`` function so that ``ha --help`` and the
light subcommands start fast. Errors our code raises on purpose (``ha_msgs_py.errors.HAError``
and its subclasses) and file-system errors (``OSError``) end the process with one clear line and
exit status 2, except a full disk (``ENOSPC``, ``EDQUOT``): one line naming the file, exit status
1 (every writer writes through a temporary file, so nothing is left half-written); anything else
is a bug and shows its traceback.
"""
from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys

from ha_msgs_py.errors import HAError

#: module paths that define subcommands, in ``ha --help`` order
SUBCOMMANDS = (
    "ha_lab.cli.data",  # ha data generate | info
    "ha_sim_bridge.cli.rollout",  # ha rollout (scripted / random env episodes, GIF)
    "ha_perception.cli.train",  # ha train
    "ha_perception.cli.perceive",  # ha perceive
    "ha_lab.cli.graph",  # ha graph build | show
    "ha_lab.cli.eval",  # ha eval
    "ha_lab.cli.sweep",  # ha sweep (a grid over one eval or graph option, Fig. 7)
    "ha_lab.cli.baseline",  # ha baseline train | build-mgs | report
    "ha_lab.cli.demo",  # ha demo (the full ROS stack)
    "ha_lab.cli.replay",  # ha replay (a recorded episode's images into perception)
    "ha_lab.cli.bag",  # ha bag info | play (ros2 bag info / play without rosbag2)
    "ha_lab.cli.view",  # ha view (the stack's topics to Foxglove, WebSocket)
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ha",
        description="Hierarchical Abstraction: rearrangement from pixels (Chang et al. 2022)."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("MUJOCO_GL", "egl")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except KeyboardInterrupt:
        print("ha: interrupted", file=sys.stderr)
        return 130
    except (HAError, OSError) as exc:
        full = isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)
        print(f"ha {args.command}: error: {'disk full: ' if full else ''}{exc}", file=sys.stderr)
        return 1 if full else 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
