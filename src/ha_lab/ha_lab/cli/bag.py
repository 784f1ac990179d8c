"""``ha bag info BAG`` and ``ha bag play BAG``: ``ros2 bag info`` and ``ros2 bag play`` for
installs without rosbag2 (``rosbag2_py`` is not on pip), on rosbag2 bags with MCAP storage
(``ha demo --record``, ``ros2 run ha_lab record``, or rosbag2's own).

``info`` prints what ``ros2 bag info`` prints, in its layout: files, size, storage id, ROS
distro, duration, start, end, message count and each topic's type, count and serialization
format. ``play`` publishes the bag onto its topics with their recorded QoS and timing
(:mod:`ha_lab.player`): ``--rate``, ``--loop``, ``--topics``, ``--clock [HZ]`` (``/clock`` for
nodes with ``use_sim_time``), ``--delay``; Ctrl-C (or SIGTERM) ends it cleanly. A bag whose
recording never finished (no metadata.yaml or MCAP footer) is read up to its last complete
chunk; one line on stderr says what was recovered (:mod:`ha_lab.bag_read`).
"""
from __future__ import annotations

import argparse
import os
import time

from ha_msgs_py.fields import bounded_float


def register(subparsers) -> None:
    p = subparsers.add_parser("bag", help="ros2 bag info / play for installs without rosbag2")
    sub = p.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True
    info = sub.add_parser("info", help="print what ros2 bag info prints")
    info.add_argument("bag", help="a bag directory (metadata.yaml + .mcap) or one .mcap file")
    info.add_argument("-t", "--topic-name", action="store_true", help="only the topic names")
    info.set_defaults(func=_info)
    play = sub.add_parser("play", help="publish a bag onto its topics, as ros2 bag play does",
                          formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    play.add_argument("bag", help="a bag directory (metadata.yaml + .mcap) or one .mcap file")
    play.add_argument("-r", "--rate", type=bounded_float(0.0, 1000.0, above=True), default=1.0,
                      help="playback speed: 2 plays twice as fast (> 0)")
    play.add_argument("-l", "--loop", action="store_true",
                      help="start again from the beginning at the end, until Ctrl-C")
    play.add_argument("--topics", nargs="+", metavar="TOPIC", default=None,
                      help="play only these topics (resolved names, e.g. /ha/camera/image)")
    play.add_argument("--clock", type=bounded_float(0.0, 10_000.0), nargs="?", const=40.0,
                      default=0.0,
                      metavar="HZ", help="publish the bag's time on /clock at HZ (40 when "
                                         "given alone), for nodes with use_sim_time")
    play.add_argument("-d", "--delay", type=bounded_float(0.0, 86400.0), default=0.0,
                      help="s to wait after creating the publishers, before the first message "
                           "(lets subscribers discover them)")
    play.set_defaults(func=_play)


def _size(n: int) -> str:
    """ros2 bag info's file size: B, KiB, MiB, ... with one decimal past bytes."""
    units, size, i = ("B", "KiB", "MiB", "GiB", "TiB"), float(n), 0
    while size >= 1024 and i < 4:
        size, i = size / 1024, i + 1
    return f"{size:.{0 if i == 0 else 1}f} {units[i]}"


def _seconds(ns: int) -> str:
    return f"{ns // 10**9}.{ns % 10**9:09d}"


def _time_point(ns: int) -> str:
    """ros2 bag info's time: local date and time with nanoseconds, then seconds since the
    epoch."""
    t = time.localtime(ns // 10**9)
    return (f"{time.strftime('%b %e %Y', t)} {time.strftime('%H:%M:%S', t)}.{ns % 10**9:09d} "
            f"({_seconds(ns)})")


def _service_event(name: str, msgtype: str) -> bool:
    """Whether a topic holds a service's events (rosbag2 records services so)."""
    return ("/srv/" in msgtype and msgtype.endswith("_Event")
            and name.endswith("/_service_event"))


def bag_info_text(bag) -> str:
    """``ros2 bag info``'s text of an opened bag (:class:`ha_lab.bag_read.Bag`)."""
    pad = " " * 19
    files = [os.path.relpath(f, bag.path) if bag.path.is_dir() else f.name for f in bag.files]
    topics = [t for t in bag.topics.values() if not _service_event(t.name, t.type)]
    services = [t for t in bag.topics.values() if _service_event(t.name, t.type)]
    lines = ["", "Files:             " + f"\n{pad}".join(files),
             f"Bag size:          {_size(bag.size)}",
             f"Storage id:        {bag.storage_identifier}",
             f"ROS Distro:        {bag.ros_distro or 'unknown'}",
             f"Duration:          {_seconds(bag.end_ns - bag.start_ns)}s",
             f"Start:             {_time_point(bag.start_ns)}",
             f"End:               {_time_point(bag.end_ns)}",
             f"Messages:          {sum(t.message_count for t in topics)}",
             "Topic information: " + f"\n{pad}".join(
                 f"Topic: {t.name} | Type: {t.type} | Count: {t.message_count} | "
                 f"Serialization Format: {t.serialization_format}" for t in topics),
             f"Service:           {len(services)}",
             "Service information: " + f"\n{pad}  ".join(
                 f"Service: {t.name[:-len('/_service_event')]} | "
                 f"Type: {t.type[:-len('_Event')]} | Event Count: {t.message_count} | "
                 f"Serialization Format: {t.serialization_format}" for t in services)]
    return "\n".join(lines)


def _info(args) -> int:
    from ..bag_read import open_bag

    bag = open_bag(args.bag)
    print("\n".join(bag.topics) if args.topic_name else bag_info_text(bag))
    return 0


def _play(args) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # before rclpy is imported
    import signal
    import threading

    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from ha_msgs_py.errors import UsageError

    from ..bag_read import open_bag
    from ..player import BagPlayer

    if not args.rate > 0 or args.delay < 0:
        raise UsageError(f"--rate must be > 0 and --delay >= 0, got {args.rate} and {args.delay}")
    bag = open_bag(args.bag)
    context = Context()
    rclpy.init(context=context)
    node, played = None, 0
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler) if main else None
    try:
        node = Node("ha_bag_player", context=context)
        player = BagPlayer(node, bag, args.topics, args.clock)
        for name, why in player.left_out.items():
            print(f"ha bag play: not playing {name}: {why}")
        total = sum(bag.topics[t].message_count for t in player.publishers)
        print(f"playing {total} messages on {len(player.publishers)} topics of {args.bag} at "
              f"rate {args.rate:g}{', looping' if args.loop else ''} (Ctrl-C ends it)",
              flush=True)
        time.sleep(args.delay)
        played = player.play(args.rate, args.loop)
        print(f"played {played} messages")
    except KeyboardInterrupt:
        print("ha bag play: stopped (interrupted)")
    finally:
        if main:
            signal.signal(signal.SIGTERM, previous)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return 0
