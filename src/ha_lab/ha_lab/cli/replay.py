"""``ha replay BAG``: a recorded episode's camera and goal frames into a running perception (and
planner), one frame at a time, each compared with the slot states recorded for it.

    ros2 run ha_perception perception &          # the checkpoint to debug
    ros2 run ha_planner planner --ros-args -p mode:=auto -p markers:=true &   # optional
    ha replay out/bags/block-rearrange-4-objects

``--in-process`` starts perception (``--checkpoint``, ``--env``, and the recorded slot count) in
this process instead; a running one must have the recorded ``num_slots``, which ``ha replay BAG
--slots`` prints (and the replay says before it starts). Prints one line per frame (the largest
|replayed - recorded| of z, s and attn) and the worst of all. The exit status is 1 when the
replay matches nothing (perception has another slot count: the first such frame ends it), when
a difference is not finite, or, with ``--tolerance``, larger than it. See :mod:`ha_lab.replay`.
"""
from __future__ import annotations

import argparse
import math
import os

from ha_msgs_py.envs import DEFAULT_ENV, ENV_NAMES
from ha_msgs_py.fields import bounded_float


def register(subparsers) -> None:
    p = subparsers.add_parser("replay", help="feed a recorded episode's images into perception "
                                             "and compare its slot states with the recorded ones",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("bag", help="a bag directory from ha demo --record or ros2 run ha_lab record")
    p.add_argument("--namespace", default="", help="the recorded stack's namespace, e.g. /cell1")
    p.add_argument("--in-process", action="store_true",
                   help="start a perception node in this process (else one must be running)")
    p.add_argument("--env", default=DEFAULT_ENV, choices=ENV_NAMES,
                   help="--in-process: env of the shipped checkpoint")
    p.add_argument("--checkpoint", default="",
                   help="--in-process: dSLATE checkpoint (default: the env's shipped one)")
    p.add_argument("--timeout", type=bounded_float(0.0, 86400.0, above=True), default=30.0,
                   help="s to wait for each frame (> 0)")
    p.add_argument("--tolerance", type=bounded_float(0.0), default=None,
                   help="exit 1 when a slot state differs from the recorded one by more")
    p.add_argument("--quiet", action="store_true", help="print the summary line only")
    p.add_argument("--slots", action="store_true",
                   help="print the bag's slot count K (num_slots for perception) and exit")
    p.set_defaults(func=_run)


def _line(result) -> str:
    if result.diff is None:
        return f"{result.stream} {result.stamp}: replayed (nothing recorded to compare)"
    if result.note:
        return f"{result.stream} {result.stamp}: {result.note}"
    parts = ", ".join(f"{k} {v:.2e}" for k, v in result.diff.items())
    return f"{result.stream} {result.stamp}: max |replayed - recorded| {parts}"


def _run(args) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # before rclpy is imported
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from ha_msgs_py.errors import OperationError

    from ..replay import ReplayNode, recorded_slots, recorded_source, replay_plan

    frames = replay_plan(args.bag, args.namespace)
    slots = recorded_slots(frames)
    if args.slots:
        if slots is None:
            raise OperationError(f"bag {args.bag} holds no slot states")
        print(slots)
        return 0
    if recorded_source(frames) == "oracle":
        raise OperationError(f"bag {args.bag}: its slot states are the oracle's (recorded with "
                             "entities oracle), not dSLATE's: nothing to replay perception "
                             "against; record a stack with entities dslate")
    if not args.quiet:
        print(f"{args.bag}: {sum(f.stream != 'status' for f in frames)} frames; "
              + ("no slot states recorded (nothing to compare)" if slots is None else
                 f"slot states of K={slots} recorded (perception must run with num_slots "
                 f"{slots})"))
    if args.in_process:  # a bad checkpoint is one line now, not a wait for frames that never come
        from ha_perception.api import default_checkpoint
        from ha_perception.checkpoint import load_model

        load_model(args.checkpoint or default_checkpoint(args.env))
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes = []
    try:
        if args.in_process:
            from ha_perception.node import PerceptionNode
            from ha_perception.node_params import ANY_SIZE

            # the bag's frames at whatever size they were recorded, resized to the model's input
            params = {"env": args.env, "checkpoint": args.checkpoint, "image_size": ANY_SIZE,
                      "num_slots": slots or 0}
            nodes.append(PerceptionNode(context=context, namespace=args.namespace or None,
                                        parameter_overrides=[Parameter(k, value=v)
                                                             for k, v in params.items()]))
            if not nodes[-1].model_loaded:
                raise OperationError(f"perception could not load {args.checkpoint or args.env} "
                                     f"(its error above); nothing replayed")
        node = ReplayNode(context=context, namespace=args.namespace or None)
        nodes.append(node)
        for n in nodes:
            executor.add_node(n)
        node.wait_for_perception(executor, args.timeout)
        results = node.play(executor, frames, timeout=args.timeout,
                            report=None if args.quiet else lambda r: print(_line(r)))
    finally:
        executor.shutdown()
        for n in reversed(nodes):
            n.destroy_node()
        rclpy.try_shutdown(context=context)
    worst = max((r.worst for r in results), default=0.0)
    print(f"replayed {len(results)} frames of {args.bag}: worst |replayed - recorded| "
          f"{worst:.2e}")
    mismatch = next((r.note for r in results if r.note), None)
    if mismatch is not None:
        print(f"ha replay: nothing compared: {mismatch}")
        return 1
    if not math.isfinite(worst):
        print("ha replay: a replayed slot state is not finite")
        return 1
    if args.tolerance is not None and worst > args.tolerance:
        print(f"ha replay: slot states differ from the recording by {worst:.2e} > "
              f"--tolerance {args.tolerance}")
        return 1
    return 0
