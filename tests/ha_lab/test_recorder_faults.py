"""The recorder node under faults (issue 40): it keeps every message of a burst, a bag path it
cannot make ends it in one line, and a full disk stops the recording at once while the stack
runs on unrecorded, saying so."""
import os
import subprocess
import sys

import pytest
from bag_helpers import in_small_disk, needs_unshare
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from ha_lab.bag import read_bag
from ha_lab.recorder import QUEUE, RecorderNode
from ha_msgs_py import topics
from ha_planner.shipped import default_graph_dir

pytestmark = pytest.mark.timeout(180)
GRAPH = str(default_graph_dir("block-rearrange", "oracle"))


def test_the_recorder_keeps_every_message_of_a_burst(ros, tmp_path):
    """A burst faster than the recorder takes messages waits in its queue (depth QUEUE); with
    the publishers' depth 1 it would keep only the newest."""
    rec = ros.add(RecorderNode(context=ros.context, parameter_overrides=[
        Parameter("bag", value=str(tmp_path / "b"))]))
    pub = ros.probe.create_publisher(DiagnosticArray, topics.EPISODE_STATUS, QoSProfile(
        depth=QUEUE, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    ros.wait_for(lambda: pub.get_subscription_count() > 0, what="the recorder's subscription")
    burst = 50
    for i in range(burst):  # no spinning in between: the recorder takes none of them yet
        pub.publish(DiagnosticArray(status=[DiagnosticStatus(name=str(i))]))
    topic = "/" + topics.EPISODE_STATUS
    ros.wait_for(lambda: rec.writer.counts[topic] >= burst, what="the whole burst recorded")
    ros.remove(rec)
    names = [m.data for m in read_bag(tmp_path / "b", [topic])]
    assert len(names) == burst


def _recorder_process(bag: str, wrap: str = "") -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "ha_lab.recorder", "--ros-args", "-p", f"bag:={bag}"]
    if wrap:
        command = ["unshare", "-rm", "sh", "-c", wrap + " ".join(command)]
    return subprocess.run(command, capture_output=True, text=True, timeout=60,
                          stdin=subprocess.DEVNULL)


def _one_line(proc, *wanted: str) -> None:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("recorder: error: bag") and "Traceback" not in proc.stderr
    for text in wanted:
        assert text in lines[0], lines[0]


def test_a_looping_or_too_long_bag_path_ends_the_recorder_in_one_line(tmp_path):
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    _one_line(_recorder_process(str(tmp_path / "a" / "bag")), "Too many levels of symbolic")
    _one_line(_recorder_process(str(tmp_path / ("x" * 300))), "File name too long")


@needs_unshare
def test_a_read_only_bag_path_ends_the_recorder_in_one_line(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    proc = _recorder_process(str(ro / "bag"), wrap=f"mount -t tmpfs -o ro tmpfs {ro} && ")
    _one_line(proc, "Read-only file system", str(ro / "bag"))


@needs_unshare
def test_a_full_disk_stops_the_recording_and_the_stack_runs_on_unrecorded(tmp_path):
    """The bag's header fits the disk (20 kB), its first chunk does not."""
    proc = in_small_disk(tmp_path, f"""
        import sys
        from ha_lab.cli import main
        out = {str(tmp_path / "out")!r}
        rc = main(["demo", "--entities", "oracle", "--objects", "3", "--episodes", "4",
                   "--in-process", "--graph", {GRAPH!r}, "--out", out,
                   "--record", DISK + "/bags"])
        print("demo exit", rc, flush=True)
        sys.exit(main(["bag", "info", DISK + "/bags/block-rearrange-3-objects"]))
    """, size="20k")
    out, err = proc.stdout, proc.stderr
    assert proc.returncode == 0, err
    mcap = f"{tmp_path}/disk/bags/block-rearrange-3-objects/block-rearrange-3-objects_0.mcap"
    said = [line for line in out.splitlines() if "recording stopped" in line]
    assert len(said) == 1 and said[0].endswith("; the stack runs on unrecorded"), out
    assert f"No space left on device writing {mcap}; the bag holds the " in said[0]
    assert err.count("recording stopped") == 1  # the recorder's log, once
    assert "episode 4/4" in out and "demo exit 0" in out and "(incomplete: see above)" in out
    assert "Traceback" not in err
    # ha bag info reads what the full disk left
    assert "metadata rebuilt from the MCAP file" in err and "Storage id:        mcap" in out
    assert not os.path.exists(mcap)  # the disk was this test's own


def test_run_stack_refuses_a_bag_path_before_it_starts_a_node_process(tmp_path):
    """Found by hand (issue 40's sweep): run_stack refused a looping --record path in one line,
    but only after it had started the node processes, which it then stopped while Python was
    still importing them: a KeyboardInterrupt traceback in two node logs."""
    from ha_lab.cli.stack import run_stack
    from ha_lab.cli.stack_config import StackConfig
    from ha_msgs_py.errors import UsageError

    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    logs = tmp_path / "logs"
    with pytest.raises(UsageError, match="Too many levels of symbolic links"):
        run_stack(StackConfig.of(objects=3, episodes=1, entities="oracle", in_process=False,
                                 record=str(tmp_path / "a" / "bag"), log_dir=str(logs)),
                  report=lambda _: None)
    assert not list(logs.glob("*.log"))
