"""Each node's ``main()`` (what ``ros2 run`` calls) ends with one line and status 2 on a bad
parameter.

These run in process on rclpy's default context, which ``run_node`` initialises and shuts down.
"""
import pytest

from ha_perception.node import main as perception_main
from ha_planner.node import main as planner_main
from ha_sim_bridge.node import main as sim_bridge_main

pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize("main, name, bad", [
    (sim_bridge_main, "sim_bridge", "objects:=0"),
    (perception_main, "perception", "threads:=-1"),
    (planner_main, "planner", "mode:=sometimes"),
])
def test_main_refuses_a_bad_start_up_parameter_in_one_line(main, name, bad, capsys):
    assert main(["--ros-args", "-p", bad, "-r", f"__node:={name}_main_test"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert (len(err) == 1 and err[0].startswith(f"{name}: error: ")
            and bad.split(":=")[0] in err[0]), err


# ---- params files (issue #40): checked before rcl reads them, one line naming file and key ------
def _params_file(tmp_path, text: str | bytes):
    path = tmp_path / "params.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


@pytest.mark.parametrize("text, said", [
    ("/**:\n  ros__parameters:\n    objets: 7\n",
     "section '/**': 'objets' is not a parameter of sim_bridge (did you mean 'objects'?)"),
    ("simbridge:\n  ros__parameters:\n    objects: 7\n",
     "section 'simbridge' matches no node of the stack (sim_bridge, perception, planner, "
     "recorder, in any namespace; /** matches any)"),
    ("sim_bridge:\n  ros__parameters:\n    objects: 7\n",  # under -r __ns:=/cell1: not it
     "section 'sim_bridge' does not match this node, /cell1/sim_bridge (name it "
     "/cell1/sim_bridge, or /**/sim_bridge for any namespace)"),
    (bytes(range(128, 256)), "is not YAML: invalid start byte at byte 0"),
    ("/**:\n  ros__parameters:\n    objects: [7\n", "is not YAML: expected ',' or ']', but got "
                                                    "'<stream end>' at line 4, column 1"),
    ("just words\n", "is not a parameters file: it holds a str, not node names with "
                     "ros__parameters"),
    ("sim_bridge:\n  objects: 7\n", "section 'sim_bridge' is not a ros__parameters mapping"),
])
def test_a_params_file_that_does_not_suit_the_node_is_one_line_and_it_does_not_start(
        tmp_path, capsys, monkeypatch, text, said):
    import rclpy

    monkeypatch.setattr(rclpy, "init", lambda *a, **k: pytest.fail("the node started"))
    path = _params_file(tmp_path, text)
    assert sim_bridge_main(["--ros-args", "-r", "__ns:=/cell1", "--params-file", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"sim_bridge: error: params file {path}"), err
    assert said in err[0], err


@pytest.mark.parametrize("value, why", [("seven", "expecting type 'INTEGER'"),
                                        ("99", "out of range")])
def test_a_bad_value_from_a_params_file_names_the_file(tmp_path, capsys, value, why):
    """Found by hand (issue 40's sweep): ``objects: seven`` or ``objects: 99`` in a params file
    was one line that did not say which of the node's files or -p flags set it."""
    path = _params_file(tmp_path, f"/**:\n  ros__parameters:\n    objects: {value}\n")
    argv = ["--ros-args", "-r", "__node:=sim_bridge", "--params-file", str(path)]
    assert sim_bridge_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and why in err[0], err
    assert err[0].endswith(f"(set by params file {path}, section '/**')"), err


def test_where_a_parameter_is_set_names_each_flag_and_file_that_sets_it(tmp_path):
    from ha_msgs_py.params_files import set_by

    path = _params_file(tmp_path, "/**/planner:\n  ros__parameters:\n    mode: auto\n"
                                  "sim_bridge:\n  ros__parameters:\n    objects: 4\n")
    argv = ["x", "--ros-args", "--params-file", str(path)]
    assert set_by(argv, "planner", "mode") == f"params file {path}, section '/**/planner'"
    assert set_by(argv, "planner", "objects") is None  # its section is the sim bridge's
    assert set_by([*argv, "-p", "objects:=5"], "sim_bridge", "objects") == (
        f"params file {path}, section 'sim_bridge' and -p objects:=5")
    assert set_by(["x", "--ros-args", "-p", "planner:mode:=auto"], "planner", "mode") == (
        "-p planner:mode:=auto")
    assert set_by(["x", "--ros-args", "-p", "planner:mode:=auto"], "sim_bridge", "mode") is None
    assert set_by(["x"], "planner", "mode") is None


@pytest.mark.parametrize("main, name, key, meant", [
    (perception_main, "perception", "num_slot", "num_slots"),
    (planner_main, "planner", "graf", "graph")])
def test_every_node_names_a_misspelt_key(tmp_path, capsys, monkeypatch, main, name, key, meant):
    import rclpy

    monkeypatch.setattr(rclpy, "init", lambda *a, **k: pytest.fail("the node started"))
    path = _params_file(tmp_path, f"/**/{name}:\n  ros__parameters:\n    {key}: 1\n")
    assert main(["--ros-args", "--params-file", str(path)]) == 2
    assert capsys.readouterr().err == (f"{name}: error: params file {path}: section "
                                       f"'/**/{name}': {key!r} is not a parameter of {name} "
                                       f"(did you mean {meant!r}?)\n")


def test_a_file_for_the_whole_stack_and_rclpys_own_parameters_pass(tmp_path):
    from ha_msgs_py.params_files import check_params_file

    path = _params_file(tmp_path, (
        "/**:\n  ros__parameters:\n    use_sim_time: false\n"
        "/cell1/sim_bridge:\n  ros__parameters:\n    objects: 5\n"
        "/**/perception:\n  ros__parameters:\n    num_slots: 6\n"
        "/cell1/*:\n  ros__parameters:\n    qos_overrides:\n      /x:\n        depth: 1\n"
        "planner:\n  ros__parameters:\n    mode: auto\n"))
    check_params_file(str(path), "/cell1/sim_bridge", ["objects"])
    check_params_file(str(path), "/cell1/perception", ["num_slots"])
    check_params_file(str(path), "/planner", ["mode"])


#: (section, node, whether rcl applies the section to the node), as measured with rcl (Jazzy)
RCL_MATCHES = [
    ("sim_bridge", "/sim_bridge", True), ("sim_bridge", "/cell1/sim_bridge", False),
    ("/**", "/a/b/sim_bridge", True), ("**", "/cell1/sim_bridge", True),
    ("/*/sim_bridge", "/sim_bridge", False), ("/*/sim_bridge", "/cell1/sim_bridge", True),
    ("/*/sim_bridge", "/a/b/sim_bridge", False), ("/**/sim_bridge", "/sim_bridge", True),
    ("/**/sim_bridge", "/a/b/sim_bridge", True), ("cell1/sim_bridge", "/cell1/sim_bridge", True),
    ("/cell1/*", "/sim_bridge", False), ("/cell1/*", "/cell1/sim_bridge", True),
    ("/*", "/sim_bridge", True), ("/*", "/cell1/sim_bridge", False)]


@pytest.mark.parametrize("section, node, applies", RCL_MATCHES)
def test_sections_match_nodes_as_rcl_matches_them(section, node, applies):
    from ha_msgs_py.params_files import section_matches

    assert section_matches(section, node) is applies


def test_remappings_name_the_node_the_files_are_checked_for():
    from ha_msgs_py.params_files import node_name, params_files

    argv = ["x", "--ros-args", "-p", "a:=1", "-r", "__ns:=/cell1", "--params-file", "f.yaml",
            "-r", "other:__node:=no", "--", "--params-file", "not-ros", "--ros-args", "--remap",
            "sim_bridge:__node:=sim2"]
    assert node_name(argv, "sim_bridge") == "/cell1/sim2"
    assert params_files(argv) == ["f.yaml"]


def test_the_nodes_own_params_files_pass_and_name_their_nodes(monkeypatch):
    """Each committed config/<node>.yaml passes its node's check, and each node's main starts
    run_node with a name of params_files.NODE_NAMES."""
    import dataclasses
    import importlib
    from pathlib import Path

    from ha_msgs_py.params_files import NODE_NAMES, check_params_file

    root = Path(__file__).resolve().parents[2]
    names = []
    for module in ("ha_sim_bridge.node", "ha_perception.node", "ha_planner.node",
                   "ha_lab.recorder"):
        mod = importlib.import_module(module)
        monkeypatch.setattr(mod, "run_node", lambda f, name, *a, **k: names.append((name, k, a)))
        mod.main([])
        name, kw, args = names[-1]
        config = kw.get("config") or args[1]
        package = module.split(".")[0]
        check_params_file(str(root / "src" / package / "config" / f"{name}.yaml"), f"/{name}",
                          [f.name for f in dataclasses.fields(config)])
    assert tuple(n for n, *_ in names) == NODE_NAMES


#: a node that a SIGINT stops (``when`` is "running": from its timer; "cleanup": a second one
#: while it is destroyed, as a late or repeated Ctrl-C comes); it says when its cleanup ends
SIGINT_NODE = """
import os, signal, sys, time
import rclpy
from rclpy.node import Node
from ha_msgs_py.node_main import run_node

class Stopped(Node):
    def __init__(self):
        super().__init__("stopped_node")
        self.create_timer(0.05, lambda: os.kill(os.getpid(), signal.SIGINT))

    def destroy_node(self):
        if sys.argv[1] == "cleanup":
            os.kill(os.getpid(), signal.SIGINT)
        end = time.monotonic() + 0.2
        while time.monotonic() < end:  # Python bytecodes: where a KeyboardInterrupt would come
            pass
        print("cleaned up", flush=True)
        super().destroy_node()

sys.exit(run_node(Stopped, "stopped_node"))
"""


@pytest.mark.parametrize("when", ["running", "cleanup"])
def test_a_sigint_stops_the_node_and_never_cuts_its_cleanup_short(when):
    import os
    import signal
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", SIGINT_NODE, when], capture_output=True,
                          text=True, timeout=60, env=dict(os.environ),
                          preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert (proc.returncode, proc.stdout) == (0, "cleaned up\n"), proc.stderr
    assert "Traceback" not in proc.stderr


#: a node whose callback is in flight when the stop signal comes (a step of the sim bridge when
#: run_stack stops the stack): it publishes and logs after the signal, then the node stops
LATE_PUBLISH_NODE = """
import os, signal, sys
from rclpy.node import Node
from std_msgs.msg import String
from ha_msgs_py.node_main import run_node

class LatePublisher(Node):
    def __init__(self):
        super().__init__("late_publisher")
        self.pub = self.create_publisher(String, "late", 1)
        self.create_timer(0.05, self.step)
        self.steps = 0

    def step(self):
        self.steps += 1
        os.kill(os.getpid(), getattr(signal, sys.argv[1]))
        self.pub.publish(String(data="the step's last message"))
        self.get_logger().info(f"step {self.steps} published after the signal")
        print("context up" if self.context.ok() else "context down", flush=True)

sys.exit(run_node(LatePublisher, "late_publisher"))
"""


@pytest.mark.parametrize("sig,sigint", [("SIGTERM", "SIG_DFL"), ("SIGINT", "SIG_IGN"),
                                        ("SIGINT", "SIG_DFL")])
def test_a_callback_in_flight_at_the_stop_publishes_and_the_node_stops(sig, sigint):
    """Seen by hand: run_stack started by a script's ``&`` (SIGINT ignored), stopped; the sim
    bridge's step in flight published on the shut-down context and the node's log ended with an
    RCLError traceback; and a recorder's last line failed with rcl's "Failed to publish log message
    to rosout" (issue #40). The context now stays up until the node is destroyed: the step's
    publish and log line go out, the spin ends at its next look at the signal, exit 0."""
    import os
    import signal
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", LATE_PUBLISH_NODE, sig], capture_output=True,
                          text=True, timeout=60, env=dict(os.environ),
                          preexec_fn=lambda: signal.signal(signal.SIGINT,
                                                           getattr(signal, sigint)))
    assert proc.stdout == "context up\n", proc.stdout  # one step, its publish on a live context
    assert proc.returncode == 0, proc.stderr
    assert "step 1 published after the signal" in proc.stderr
    assert "Failed" not in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
