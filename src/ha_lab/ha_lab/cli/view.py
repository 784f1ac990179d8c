"""``ha view``: serve a running stack's topics to Foxglove over its WebSocket protocol (the
foxglove-sdk extra; :mod:`ha_lab.viewer`), until Ctrl-C.

    ha view                         # ws://127.0.0.1:8765, the stack in the root namespace
    ha view --namespace /cell1      # a namespaced stack

In Foxglove: Open connection > Foxglove WebSocket > ws://127.0.0.1:8765, then import the layout
``share/ha_lab/viz/ha.foxglove.json`` (docs/ROS.md, "Looking at it").
"""
from __future__ import annotations

import os

from ha_msgs_py.fields import bounded_int


def register(subparsers) -> None:
    p = subparsers.add_parser("view", help="serve the stack's topics to Foxglove (WebSocket; "
                                           "needs the foxglove-sdk extra)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (0.0.0.0: every interface)")
    p.add_argument("--port", type=bounded_int(0, 65535), default=8765,
                   help="TCP port (0: any free one, printed)")
    p.add_argument("--namespace", default="", help="the stack's namespace, e.g. /cell1")
    p.set_defaults(func=_run)


def _run(args) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # before rclpy is imported
    from ..viewer import ViewerNode, foxglove_sdk

    foxglove = foxglove_sdk()  # one line, before anything starts, when the extra is missing
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init()
    server, node = None, None
    try:
        server = foxglove.start_server(name="ha", host=args.host, port=args.port)
        node = ViewerNode(namespace=args.namespace or None)
        print(f"ha view: {len(node.channels)} topics on ws://{args.host}:{server.port} (Foxglove: "
              f"Open connection > Foxglove WebSocket); Ctrl-C to stop", flush=True)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if server is not None:
            server.stop()
        rclpy.try_shutdown()
    return 0
