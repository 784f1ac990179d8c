"""``python -m ha_msgs_py.start MODULE [ARGS...]``: run the node of ``MODULE`` (its ``main``) with
``ARGS`` as :func:`ha_msgs_py.node_main.run_module` does. The stack starts its node processes so
(ha_lab.cli.launch), not with ``python -m MODULE``: a stop that comes while the node module still
imports then ends the process quietly, where ``-m`` would print a KeyboardInterrupt traceback."""
import sys

from .node_main import run_module


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0].startswith("-"):
        print("usage: python -m ha_msgs_py.start MODULE [ARGS...]", file=sys.stderr)
        return 2
    return run_module(argv[0], argv)


if __name__ == "__main__":
    sys.exit(main())
