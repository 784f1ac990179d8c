"""The stack's node processes (ha_lab.cli.launch) under a stop that comes before the node is up:
a SIGINT while the node module still imports (torch, rclpy: the first second of a stack) ends
the process as a stop, with no KeyboardInterrupt traceback in its log, also where the runner
was started with SIGINT ignored (nohup, a script's `cmd &`: its children inherit that, and the
stop was lost until the SIGKILL of stop()'s timeout; issue 40, a loaded full-suite run)."""
import signal
import socket
import sys

import pytest

from ha_lab.cli.launch import NodeGroup, NodeSpec

pytestmark = pytest.mark.timeout(120)

# a node module whose import takes as long as it is let (the stop comes during it); it says it
# has begun by connecting to the test's socket, so the test waits on that, not on a log's content
SLOW_IMPORT = '''
import os, signal, socket
print("importing", flush=True)
socket.create_connection(("127.0.0.1", int(os.environ["HA_TEST_IMPORTING_PORT"]))).close()
signal.pause()  # until the stop comes
def main(argv):
    return 0
'''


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
    with socket.create_server(("127.0.0.1", 0)) as importing:
        importing.settimeout(60)  # the node module has begun to import: it connects
        monkeypatch.setenv("HA_TEST_IMPORTING_PORT", str(importing.getsockname()[1]))
        group = NodeGroup([NodeSpec("slow", "slow_import_node")], tmp_path / "logs")
        with group:
            importing.accept()[0].close()
            codes = group.stop()
    text = (tmp_path / "logs" / "slow.log").read_text()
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
