"""The one ``main()`` body every HA node shares: ``--help``, init, spin, clean shutdown, one-line
errors; and the parameters file of a node's defaults (``config/<node>.yaml``), both derived from
the node's config dataclass (:mod:`ha_msgs_py.fields`). :func:`destroyed_if_init_fails` makes a
node class that refuses its start-up parameters destroy what it built before it raises."""
from __future__ import annotations

import contextlib
import dataclasses
import functools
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
    with _stop_signals() as (interrupted, own):
        return _init_and_spin(factory, name, args, interrupted, own)


def destroyed_if_init_fails(cls):
    """Class decorator for an rclpy Node subclass: where its ``__init__`` raises after the rcl
    node exists (a refused start-up parameter, a checkpoint that does not load), the node is
    destroyed before the error goes on. Left to the garbage collector, a half-built node was
    finalised at some later allocation, holding the GIL, after its context had shut down: rcl's
    node teardown then waited on Fast DDS (``DomainParticipant::set_listener``) for ever at 100%
    CPU, and a full test run hung in another test's node creation (issue 40, a loaded run)."""
    init = cls.__init__

    @functools.wraps(init)
    def __init__(self, *args, **kwargs):
        try:
            init(self, *args, **kwargs)
        except BaseException:
            _destroy_half_built(self)
            raise

    cls.__init__ = __init__
    return cls


def _destroy_half_built(node) -> None:
    """``node.destroy_node()``, or rclpy's own where the subclass's needs what was never built;
    nothing where even the rcl node was not made."""
    from rclpy.node import Node

    if getattr(node, "handle", None) is None:
        return  # rclpy's Node.__init__ failed before the rcl node: nothing to destroy
    try:
        node.destroy_node()
    except Exception:  # noqa: BLE001 - the subclass's clean-up met attributes never set
        with contextlib.suppress(Exception):  # the original error matters more
            Node.destroy_node(node)


#: seconds between the spin's looks at the stop signals noted (how soon a SIGINT stops a node)
SIGNAL_POLL_S = 0.1


@contextlib.contextmanager
def _stop_signals():
    """While a node starts, runs and stops, SIGINT and SIGTERM are noted in the list this yields
    (with True: rclpy installs no handler of its own), and the spin ends at its next look at it.
    The node is then destroyed while its context is still up, and the context shut down after:
    whatever the node or rcl logs as it ends still has its /rosout publisher (when rclpy's handler
    shut the context down first, from its own thread, such a line failed with rcl's "Failed to
    publish log message to rosout: publisher's context is invalid", and a SIGINT's
    KeyboardInterrupt could cut the cleanup short: issue #40). A second signal changes nothing.
    SIGINT stops a node also where it was ignored when the process started (``nohup``, a job a
    script starts with ``&``), as rclpy's own handler did; the previous handlers come back after.
    Outside the main thread, where Python cannot take signals, this yields False and rclpy's own
    handlers stop the node (its context shut down first)."""
    noted: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield noted, False
        return
    previous = {sig: signal.signal(sig, lambda signum, frame: noted.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield noted, True
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _spin(node, interrupted: list) -> None:
    """Spin ``node`` until a stop signal is noted or its context is shut down."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        while not interrupted and node.context.ok():
            executor.spin_once(timeout_sec=SIGNAL_POLL_S)
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=0)


def _init_and_spin(factory, name: str, args, interrupted: list, own_signals: bool) -> int:
    """:func:`run_node`'s ROS part: init, build, spin, clean up; ``interrupted`` is non-empty
    once a stop signal came (:func:`_stop_signals`; with ``own_signals`` rclpy has no handler)."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy._rclpy_pybind11 import RCLError, UnknownROSArgsError
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    try:
        rclpy.init(args=args, signal_handler_options=(SignalHandlerOptions.NO if own_signals
                                                      else SignalHandlerOptions.ALL))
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
            _spin(node, interrupted)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        if interrupted or not rclpy.ok():
            # built, or a callback in flight, while a signal came or the context went down
            # (rclpy's handler outside the main thread): whatever failed on the way, it is a stop
            pass
        elif isinstance(exc, (ValueError, ParameterException)):
            print(f"{name}: error: {exc}{_origin(exc, name, args)}", file=sys.stderr)
            return 2
        else:
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _origin(exc: Exception, name: str, args) -> str:
    """`` (set by ...)``: which ``-p`` or params file set the parameter a start-up error names
    (rclpy's ParameterException ends its message with ``: NAME``), or nothing."""
    from .params_files import set_by

    param = str(exc).rpartition(": ")[2].strip()
    where = set_by(sys.argv if args is None else args, name, param) if param else None
    return f" (set by {where})" if where else ""


def run_module(module: str, argv: list[str]) -> int:
    """Import the node module ``module`` and run its ``main(argv)``; DDS stays on this host
    unless ROS_AUTOMATIC_DISCOVERY_RANGE says otherwise (set before the module imports rclpy).
    A SIGINT before the node's own signal handling is up (while torch or rclpy still import: a
    stack stopped within its first second) is a stop like any other: exit status 0, and no
    KeyboardInterrupt traceback of the import it cut short in the node's log (issue 40)."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        return importlib.import_module(module).main(argv)
    except KeyboardInterrupt:
        return 0


def run_script(module: str) -> int:
    """``scripts/<node>.py``: the node of ``module`` on the pip-only install, with this
    process's arguments (:func:`run_module`)."""
    return run_module(module, sys.argv)
