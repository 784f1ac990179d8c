"""Start HA's nodes as child processes in one process group and stop them all, leaving no orphans.

The pip-only install has no ``launch`` package and ``ros2 run`` forwards no signals, so the stack
starts each node with ``python -m ha_msgs_py.start <package>.node --ros-args ...`` itself (a stop
that comes while the node still imports ends it quietly: :func:`ha_msgs_py.node_main.run_module`):

* every child joins one new process group (the first child leads it), so one ``killpg`` reaches
  all of them and a terminal's Ctrl-C does not hit them before the runner decides;
* each child starts with SIGINT's default disposition, also where the runner ignores SIGINT;
* on Linux each child also gets ``PR_SET_PDEATHSIG = SIGKILL``, so even a runner killed with
  SIGKILL takes its nodes along (at once: with SIGTERM, a node once took over 15 s to shut down
  in a clean-clone test run);
* :meth:`NodeGroup.stop` sends SIGINT (rclpy shuts down cleanly), waits, then SIGKILLs the group.

Each child's stdout and stderr go to ``<log_dir>/<name>.log``.
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ha_msgs_py.errors import OperationError

__all__ = ["NodeSpec", "NodeGroup"]

_PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class NodeSpec:
    """One node process: ``python -m ha_msgs_py.start module --ros-args -p key:=value ...``."""

    name: str
    module: str
    parameters: tuple[tuple[str, object], ...] = ()

    def argv(self) -> list[str]:
        args = [sys.executable, "-m", "ha_msgs_py.start", self.module, "--ros-args", "-r",
                f"__node:={self.name}"]
        for key, value in self.parameters:
            text = ("true" if value else "false") if isinstance(value, bool) else str(value)
            if text:  # an empty string is every HA node's default ("use the shipped file")
                args += ["-p", f"{key}:={text}"]
        return args


def _child_setup() -> None:  # runs in the child between fork and exec
    # SIGINT's default disposition, whatever the runner's: a runner started with SIGINT ignored
    # (nohup, a script's `cmd &`) passes that on, and a node stopped while it still imported
    # ignored the stop and ran on until the SIGKILL of stop()'s timeout
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass  # not Linux: the process group still lets stop() reach every child


class NodeGroup:
    """Child node processes in one process group (see module doc). Use as a context manager."""

    def __init__(self, specs: list[NodeSpec], log_dir: str | os.PathLike) -> None:
        self.specs = list(specs)
        self.log_dir = Path(log_dir)
        self.procs: dict[str, subprocess.Popen] = {}
        self.pgid: int | None = None

    def __enter__(self) -> "NodeGroup":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ)
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        env["PYTHONUNBUFFERED"] = "1"
        for spec in self.specs:
            with open(self.log_dir / f"{spec.name}.log", "wb") as log:
                proc = subprocess.Popen(spec.argv(), stdin=subprocess.DEVNULL, stdout=log,
                                        stderr=subprocess.STDOUT,
                                        env=env,
                                        process_group=0 if self.pgid is None else self.pgid,
                                        preexec_fn=_child_setup)
            if self.pgid is None:
                self.pgid = proc.pid
            self.procs[spec.name] = proc

    def check_alive(self) -> None:
        """RuntimeError naming the first child that has exited, with the tail of its log."""
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                raise OperationError(f"node {name} exited with status {proc.returncode}: "
                                     f"{self.log_tail(name)}")

    def log_tail(self, name: str, lines: int = 5) -> str:
        try:
            text = (self.log_dir / f"{name}.log").read_text(errors="replace")
        except OSError:
            return "(no log)"
        return " | ".join(text.strip().splitlines()[-lines:])

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """SIGINT the group, wait up to ``timeout`` s, SIGKILL what is left; returns exit codes."""
        if self.pgid is None:
            return {}
        self._signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        if any(p.poll() is None for p in self.procs.values()):
            self._signal(signal.SIGKILL)
            for proc in self.procs.values():
                proc.wait()
        self.pgid = None
        return {name: p.returncode for name, p in self.procs.items()}

    def _signal(self, sig: int) -> None:
        try:
            os.killpg(self.pgid, sig)
        except ProcessLookupError:
            pass  # every child has already exited
