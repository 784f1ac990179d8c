"""The stack's node processes (ha_lab.cli.launch) under a stop that comes before the node is up:
a SIGINT while the node module still imports (torch, rclpy: the first second of a stack) ends
the process as a stop, with no KeyboardInterrupt traceback in its log, also where the runner
was started with SIGINT ignored (nohup, a script's `cmd &`: its children inherit that, and the
stop was lost until the SIGKILL of stop()'s timeout; issue 40, a loaded full-suite run)."""
import signal
import sys
import time

import pytest

from ha_lab.cli.launch import NodeGroup, NodeSpec

pytestmark = pytest.mark.timeout(120)

# a node module whose import takes as long as it is let (the stop comes during it)
SLOW_IMPORT = '''
import signal
print("importing", flush=True)
signal.pause()  # until the stop comes
def main(argv):
    return 0
'''


def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


@pytest.mark.parametrize("runner_sigint", [signal.default_int_handler, signal.SIG_IGN],
                         ids=["default", "ignored"])
def test_a_stop_during_the_node_import_exits_quietly(tmp_path, monkeypatch, runner_sigint):
    previous = signal.signal(signal.SIGINT, runner_sigint)  # as the runner's own start left it
    try:
        _stop_during_import(tmp_path, monkeypatch)
    finally:
        signal.signal(signal.SIGINT, previous)


def _stop_during_import(tmp_path, monkeypatch) -> None:
    (tmp_path / "mods").mkdir()
    (tmp_path / "mods" / "slow_import_node.py").write_text(SLOW_IMPORT)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path / "mods") + ":" + ":".join(sys.path))
    group = NodeGroup([NodeSpec("slow", "slow_import_node")], tmp_path / "logs")
    with group:
        log = tmp_path / "logs" / "slow.log"
        _wait_for(lambda: "importing" in log.read_text(), 60, "the node module to start importing")
        codes = group.stop()
    text = log.read_text()
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text
    assert codes == {"slow": 0}


def test_a_node_module_that_imports_runs_its_main_with_the_arguments(tmp_path, monkeypatch):
    (tmp_path / "mods").mkdir()
    (tmp_path / "mods" / "echo_node.py").write_text(
        "import sys\ndef main(argv):\n    print('argv', argv[1:], flush=True)\n    return 3\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path / "mods") + ":" + ":".join(sys.path))
    group = NodeGroup([NodeSpec("echo", "echo_node", (("objects", 5),))], tmp_path / "logs")
    with group:
        group.procs["echo"].wait(timeout=60)
    assert group.procs["echo"].returncode == 3
    assert ("argv ['--ros-args', '-r', '__node:=echo', '-p', 'objects:=5']"
            in (tmp_path / "logs" / "echo.log").read_text())
