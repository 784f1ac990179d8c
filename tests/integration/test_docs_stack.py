"""The real-ROS block of docs/ROS.md, run as written: three node processes started with the
documented arguments only (``ros2 run`` is the scripts' pip-only equivalent), a reset through the
service, and the latched episode status until the episode ends. Perception takes its slot count
from the task, so the block solves at every object count, not only at the checkpoint's 4."""
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import msg_to_status

from ros_harness import sigint_default

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(300)


def _start(script: str, *ros_args: str, log: Path) -> subprocess.Popen:
    args = [sys.executable, str(ROOT / "scripts" / script)]
    if ros_args:
        args += ["--ros-args", *ros_args]
    return subprocess.Popen(args, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            env=dict(os.environ, OMP_NUM_THREADS="1"), start_new_session=True,
                            preexec_fn=sigint_default)  # it is stopped with SIGINT


@pytest.mark.parametrize("objects", [5, 7])
def test_the_docs_real_ros_block_solves_at_more_objects_than_training(ros, tmp_path, objects):
    procs = [_start("sim_bridge.py", "-p", f"objects:={objects}", log=tmp_path / "sim.log"),
             _start("perception.py", log=tmp_path / "perception.log"),
             _start("planner.py", "-p", "mode:=auto", log=tmp_path / "planner.log")]
    try:
        statuses = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)

        def ended(episode: int) -> bool:
            decoded = [msg_to_status(m) for m in statuses.msgs]
            return any(s.episode == episode and s.done for s in decoded)

        reply = ros.call(Trigger, "/" + topics.RESET_SERVICE, timeout=120)
        assert reply.success, reply.message
        episode = int(__import__("json").loads(reply.message)["episode"])
        ros.wait_for(lambda: ended(episode), timeout=120, what=f"episode {episode} to end")
        final = [msg_to_status(m) for m in statuses.msgs if msg_to_status(m).episode == episode]
        assert final[-1].terminated and final[-1].fractional_success == 1.0, final[-1]
        assert final[-1].objects == objects
        perception = (tmp_path / "perception.log").read_text()
        assert "cannot hold" not in perception  # num_slots unset: K follows the task
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
