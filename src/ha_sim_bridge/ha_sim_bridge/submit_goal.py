"""Publish a picture as the goal o_g on HA's latched goal topic.

    ros2 run ha_sim_bridge submit_goal GOAL.png [--size 64] [--timeout 10] [--no-wait] \
        [--ros-args -r __ns:=/cell1]

(or ``.venv/bin/python scripts/submit_goal.py ...`` without a colcon build).

The PNG (RGB, RGBA or grey) is sent as rgb8, once a subscriber (the sim bridge or perception) has
matched the goal topic. ROS arguments after ``--ros-args`` (a namespace, remappings) reach a
namespaced stack. By default the script then waits until the sim bridge's
episode status names this goal (it adopted it: a new episode on the current scene, see
ha_sim_bridge.session) and exits non-zero if that does not happen within ``--timeout`` s, e.g. when
the image size differs from the sim's ``image_size`` (``--size`` resizes, nearest neighbour).
``--no-wait`` only waits until every matched subscriber has acknowledged the sample (for stacks
without a sim bridge).
"""
import argparse
import os
import sys

from ha_msgs_py.fields import bounded_float, bounded_int, doc_summary
from ha_msgs_py.files import read_image

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # before rclpy is imported


def read_goal(path: str, size: int | None):
    import numpy as np

    img = read_image(path)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"{path}: expected an RGB(A) or grey image, got shape {img.shape}")
    img = img[..., :3]
    if size:
        rows = (np.arange(size) * img.shape[0] / size).astype(int)
        cols = (np.arange(size) * img.shape[1] / size).astype(int)
        img = img[rows][:, cols]
    return np.ascontiguousarray(img)


def submit(image, timeout: float, wait: bool, ros_args=None) -> int:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.duration import Duration
    from rclpy.node import Node
    from rclpy.task import Future
    from sensor_msgs.msg import Image

    from ha_msgs_py import qos, topics
    from ha_msgs_py.codecs import image_to_msg, msg_to_status
    from ha_msgs_py.errors import CodecError

    rclpy.init(args=ros_args)
    node = Node("submit_goal")
    try:
        adopted, matched = Future(), Future()
        stamp = None  # set when the goal is sent; a latched status can arrive before that

        def on_status(msg) -> None:
            try:
                if (stamp is not None and msg_to_status(msg).goal_stamp_ns == stamp
                    and not adopted.done()):
                    adopted.set_result(True)
            except CodecError:
                pass

        node.create_subscription(DiagnosticArray, topics.EPISODE_STATUS, on_status, qos.LATCHED)
        pub = node.create_publisher(Image, topics.GOAL_IMAGE, qos.LATCHED)
        poll = node.create_timer(0.01, lambda: pub.get_subscription_count() and not matched.done()
                                 and matched.set_result(True))
        rclpy.spin_until_future_complete(node, matched, timeout_sec=timeout)
        node.destroy_timer(poll)
        if not matched.done():
            print(f"submit_goal: error: nothing subscribes to "
                  f"{node.resolve_topic_name(topics.GOAL_IMAGE)} "
                  f"within {timeout:.0f} s (is the stack running, in this namespace and "
                  f"ROS_DOMAIN_ID?)", file=sys.stderr)
            return 1
        stamp = node.get_clock().now().nanoseconds
        pub.publish(image_to_msg(image, stamp))
        if not wait:
            ok = pub.wait_for_all_acked(Duration(seconds=timeout))
            print(f"goal published (stamp {stamp}); "
                  f"{'acknowledged' if ok else 'not acknowledged'}")
            return 0 if ok else 1
        rclpy.spin_until_future_complete(node, adopted, timeout_sec=timeout)
        if not adopted.done():
            print(f"submit_goal: error: no sim bridge adopted the goal within {timeout:.0f} s "
                  f"(image {image.shape[1]}x{image.shape[0]}; see the sim bridge's log)",
                  file=sys.stderr)
            return 1
        print(f"goal adopted by the sim bridge (stamp {stamp})")
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("goal", help="PNG file")
    parser.add_argument("--size", type=bounded_int(4, 4096), default=None,
                        help="resize to SIZE x SIZE first")
    parser.add_argument("--timeout", type=bounded_float(0.0, 86400.0, above=True), default=10.0,
                        help="s to wait for the sim bridge to adopt the goal (> 0)")
    parser.add_argument("--no-wait", action="store_true",
                        help="do not wait for the sim bridge to adopt it")
    return parser


def main(argv=None) -> int:
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if argv is None else [sys.argv[0], *argv]
    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    try:
        image = read_goal(args.goal, args.size)
    except (OSError, ValueError) as exc:
        print(f"submit_goal: error: {exc}", file=sys.stderr)
        return 2
    return submit(image, args.timeout, not args.no_wait, argv)


if __name__ == "__main__":
    sys.exit(main())
