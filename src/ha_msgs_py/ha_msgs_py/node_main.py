"""The one ``main()`` body every HA node shares: ``--help``, init, spin, clean shutdown, one-line
errors; and the parameters file of a node's defaults (``config/<node>.yaml``), both derived from
the node's config dataclass (:mod:`ha_msgs_py.fields`)."""
from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
import os
import signal
import sys
import threading
from collections.abc import Callable


def _value(v) -> str:
    """A parameter value as YAML (JSON scalars are YAML scalars)."""
    return json.dumps(v)


def params_yaml(config, node: str) -> str:
    """The ``--params-file`` YAML of ``config``'s defaults for the node named ``node``: keyed
    ``/**`` (any node, in any namespace), so that the file also applies to a node started under
    ``-r __ns:=/cell1`` or renamed."""
    lines = [f"# defaults of the {node} node (generated from {config.__name__}; "
             f"ros2 run ... --ros-args --params-file THIS)", "/**:", "  ros__parameters:"]
    for f in dataclasses.fields(config):
        lines.append(f"    {f.name}: {_value(f.default)}")
    return "\n".join(lines) + "\n"


def _module_name(obj) -> str:
    """The dotted module of ``obj``, also when it was run as ``python -m package.module``."""
    module = obj.__module__
    if module == "__main__":
        spec = getattr(sys.modules["__main__"], "__spec__", None)
        module = spec.name if spec is not None else module
    return module


def help_text(config, name: str, package: str, summary: str = "",
              executable: str | None = None) -> str:
    """``ros2 run <package> <executable> --help`` (the executable defaults to the node's
    ``name``): usage, ``summary`` and each parameter."""
    out = [f"usage: ros2 run {package} {executable or name} [--help] [--ros-args "
           f"[-p NAME:=VALUE]... "
           f"[--params-file FILE] [-r __ns:=/NS] [--log-level LEVEL]]", ""]
    if summary:
        out += [summary, ""]
    out.append(f"parameters (ros2 param describe /{name} NAME; defaults in "
               f"share/{package}/config/{name}.yaml):")
    for f in dataclasses.fields(config):
        meta = f.metadata
        kind = type(f.default).__name__
        extra = ""
        if meta.get("choices"):
            extra = "; one of " + ", ".join(repr(c) for c in meta["choices"])
        elif meta.get("range"):
            extra = f"; {meta['range'][0]}..{meta['range'][1]}"
        out.append(f"  {f.name} ({kind}, default {_value(f.default)}): {meta.get('help', '')}"
                   f"{extra}")
    return "\n".join(out)


def _wants_help(args) -> bool:
    """``--help`` or ``-h`` anywhere, also among the ROS arguments (``--ros-args --help``, which
    rcl itself does not know)."""
    argv = list(sys.argv[1:] if args is None else args)
    return "--help" in argv or "-h" in argv


def run_node(factory: Callable[[], object], name: str, args=None, config=None,
             executable: str | None = None) -> int:
    """Build the node with ``factory()`` and spin it until SIGINT/SIGTERM or shutdown.

    ``--help`` (or ``-h``, anywhere) prints the first paragraph of the node module's docstring and
    the parameters of ``config`` (the node's config dataclass), and exits 0 without starting the
    node. Bad ROS arguments, a ``--params-file`` that does not suit the node (not YAML, a section
    that matches no node, a key that is not one of the node's parameters:
    :func:`ha_msgs_py.params_files.check_params_files`, before rcl reads the files) and bad
    start-up parameters (``ValueError``, ``ParameterException``) end the process with one line
    on stderr and exit status 2.
    """
    if config is not None and _wants_help(args):
        from .fields import doc_summary

        module = getattr(factory, "__module__", name)
        summary = doc_summary(getattr(sys.modules.get(module), "__doc__", ""))
        print(help_text(config, name, _module_name(config).split(".")[0], summary, executable))
        return 0
    if config is not None:
        from .errors import UsageError
        from .params_files import check_params_files

        try:
            check_params_files(sys.argv if args is None else args, name,
                               (f.name for f in dataclasses.fields(config)))
        except UsageError as exc:
            print(f"{name}: error: {exc}", file=sys.stderr)
            return 2
    with _sigint_noted() as interrupted:
        return _init_and_spin(factory, name, args, interrupted)


@contextlib.contextmanager
def _sigint_noted():
    """While a node starts, runs and stops, SIGINT raises no KeyboardInterrupt: it is noted in the
    list this yields, and rclpy's handler (which calls this one after its own) shuts the context
    down, which ends the spin. So no SIGINT can cut the cleanup short: not a late one (delivered
    to a DDS thread, the KeyboardInterrupt of Python's handler could come after the shutdown it
    caused had woken the spin, and the process died of SIGINT in its cleanup, exit status -2:
    issue #40), nor a second one (a recorder's bag half closed). In the main thread only, and not
    where SIGINT is ignored (``nohup``, a job a script starts with ``&``: it stays ignored); the
    previous handler comes back after."""
    noted: list[int] = []
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is signal.SIG_IGN):
        yield noted
        return
    previous = signal.signal(signal.SIGINT, lambda signum, frame: noted.append(signum))
    try:
        yield noted
    finally:
        signal.signal(signal.SIGINT, previous)


def _init_and_spin(factory, name: str, args, interrupted: list) -> int:
    """:func:`run_node`'s ROS part: init, build, spin, clean up; ``interrupted`` is non-empty
    once a SIGINT came (:func:`_sigint_noted`)."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy._rclpy_pybind11 import RCLError, UnknownROSArgsError
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException

    try:
        rclpy.init(args=args)
    except UnknownROSArgsError as exc:  # e.g. a misspelt --ros-args flag
        print(f"{name}: error: unknown ROS arguments {exc}; see --help", file=sys.stderr)
        return 2
    except RCLError as exc:  # e.g. a --params-file that is not YAML
        print(f"{name}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    node = None
    try:
        if not interrupted:
            node = factory()
        if not interrupted:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        if interrupted or not rclpy.ok():
            # built, or a callback in flight, while a signal shut the context down (rclpy's
            # handler, also where SIGINT is ignored or the signal is SIGTERM): whatever failed
            # on the shut-down context (rcl's "publisher's context is invalid"), it is a stop
            pass
        elif isinstance(exc, (ValueError, ParameterException)):
            print(f"{name}: error: {exc}", file=sys.stderr)
            return 2
        else:
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def run_script(module: str) -> int:
    """``scripts/<node>.py``: the node of ``module`` (its ``main``) on the pip-only install, with
    this process's arguments; DDS stays on this host unless ROS_AUTOMATIC_DISCOVERY_RANGE says
    otherwise (set before the module imports rclpy)."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return importlib.import_module(module).main(sys.argv)
