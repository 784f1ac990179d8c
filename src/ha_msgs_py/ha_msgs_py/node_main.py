"""The one ``main()`` body every HA node shares: init, spin, clean shutdown, one-line errors."""
from __future__ import annotations

import os
import sys
from collections.abc import Callable


def run_node(factory: Callable[[], object], name: str, args=None) -> int:
    """Build the node with ``factory()`` and spin it until SIGINT/SIGTERM or shutdown.

    Bad start-up parameters (``ValueError``, ``ParameterException``) end the process with one
    line on stderr and exit status 2.
    """
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    try:
        node = factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
