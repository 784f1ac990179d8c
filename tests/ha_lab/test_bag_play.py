"""``ha bag info`` and ``ha bag play``: ros2 bag's info and play without rosbag2. The player's
schedule on a fake clock (exact), then live in-process (a Context per test): every message
arrives, in the recorded order, with the recorded QoS; ``--rate 2`` halves the span;
``--topics`` filters; ``/clock`` tells the bag's time; Ctrl-C ends ``ha bag play`` cleanly."""
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from bag_helpers import image
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image

from ha_lab.bag import BagWriter, open_bag
from ha_lab.cli import main as ha_main
from ha_lab.player import BagPlayer, playback_qos
from ha_msgs_py import qos, topics
from ha_msgs_py.errors import UsageError

from ros_harness import sigint_default

pytestmark = pytest.mark.timeout(120)
ROSBAG2 = Path(__file__).resolve().parents[1] / "data" / "rosbag2" / \
    "bag_with_topics_and_service_events"
CAMERA, GOAL, STATUS = ("/" + topics.CAMERA_IMAGE, "/" + topics.GOAL_IMAGE,
                        "/" + topics.EPISODE_STATUS)
T0 = 1_700_000_000 * 10**9
#: ``ha`` in a process of its own
HA = "import sys; from ha_lab.cli import main; sys.exit(main())"
#: the recording: (topic, receive time after T0 in ms), over 1.2 s
PLAN = [(GOAL, 0), (STATUS, 0), (CAMERA, 100), (STATUS, 300), (CAMERA, 400), (GOAL, 600),
        (CAMERA, 800), (STATUS, 1000), (CAMERA, 1200)]


def _status(i: int) -> bytes:
    return serialize_message(DiagnosticArray(status=[DiagnosticStatus(name=f"s{i}")]))


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("play") / "small"
    with BagWriter(path, [(CAMERA, "sensor_msgs/msg/Image", qos.CAMERA),
                          (GOAL, "sensor_msgs/msg/Image", qos.LATCHED),
                          (STATUS, "diagnostic_msgs/msg/DiagnosticArray", qos.LATCHED)]) as w:
        for i, (topic, ms) in enumerate(PLAN):
            w.write(topic, _status(i) if topic == STATUS else image(i), T0 + ms * 10**6)
    return path


class _FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def now(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        assert s >= 0
        self.t += s


class _FakeNode:
    """create_publisher's publishers note (time, topic, data) of each message."""

    def __init__(self, clock: _FakeClock) -> None:
        self.clock, self.sent, self.qos = clock, [], {}

    def create_publisher(self, cls, name, profile):
        self.qos[name] = profile
        node = self

        class Publisher:
            def publish(self, data) -> None:
                node.sent.append((node.clock.t, name, data))

        return Publisher()


def _play(bag, rate=1.0, loop=False, topics_=None, clock_hz=0.0, stop_after=None):
    clock = _FakeClock()
    node = _FakeNode(clock)
    player = BagPlayer(node, open_bag(bag), topics_, clock_hz)
    stop = threading.Event()
    if stop_after is not None:
        player.publishers = {name: _Stopping(pub, node, stop, stop_after)
                             for name, pub in player.publishers.items()}
    player.play(rate, loop, stop, clock.now, clock.sleep)
    return node


class _Stopping:
    def __init__(self, pub, node, stop, after) -> None:
        self.pub, self.node, self.stop, self.after = pub, node, stop, after

    def publish(self, data) -> None:
        self.pub.publish(data)
        if len([s for s in self.node.sent if s[1] != "/clock"]) >= self.after:
            self.stop.set()


def test_the_schedule_is_the_recorded_one_scaled_by_the_rate(bag):
    for rate in (1.0, 2.0, 0.5):
        node = _play(bag, rate)
        assert [(round(t - 100.0, 6), name) for t, name, _ in node.sent] == [
            (round(ms / 1000 / rate, 6), topic) for topic, ms in PLAN]
    node = _play(bag, topics_=[GOAL])
    assert [name for _, name, _ in node.sent] == [GOAL, GOAL] and set(node.qos) == {GOAL}
    node = _play(bag, loop=True, stop_after=len(PLAN) + 3)  # again from the start
    assert [name for _, name, _ in node.sent] == [t for t, _ in PLAN] + [t for t, _ in PLAN[:3]]
    assert node.sent[len(PLAN)][0] - 100.0 == pytest.approx(1.2)  # no gap at the loop


def test_the_clock_says_the_bags_time_at_its_rate(bag):
    node = _play(bag, rate=2.0, clock_hz=20.0)
    ticks = [(t - 100.0, msg.clock.sec * 10**9 + msg.clock.nanosec)
             for t, name, msg in node.sent if name == "/clock"]
    assert len(ticks) == pytest.approx(0.6 * 20, abs=1)  # 20 Hz of wall time over 0.6 s
    for wall, bag_ns in ticks:  # bag time runs twice as fast as the wall clock
        assert bag_ns == pytest.approx(T0 + wall * 2 * 10**9, abs=10**3)
    assert node.qos["/clock"].reliability == ReliabilityPolicy.BEST_EFFORT


def test_each_topic_plays_with_its_recorded_qos(bag):
    b = open_bag(bag)
    camera, goal = (playback_qos(b.topics[t].offered_qos_profiles) for t in (CAMERA, GOAL))
    assert (camera.reliability, camera.durability, camera.depth) == (
        qos.CAMERA.reliability, qos.CAMERA.durability, qos.CAMERA.depth)
    assert (goal.reliability, goal.durability, goal.depth) == (
        qos.LATCHED.reliability, qos.LATCHED.durability, qos.LATCHED.depth)
    # rosbag2's offers keep no depth (history unknown): rmw's default depth, as rosbag2 plays
    theirs = playback_qos(open_bag(ROSBAG2, report=None).topics["/test_topic1"]
                          .offered_qos_profiles)
    assert theirs.depth == 10 and theirs.durability == DurabilityPolicy.VOLATILE


def test_a_bag_of_types_not_installed_names_them_and_plays_the_rest():
    player = BagPlayer(_FakeNode(_FakeClock()), open_bag(ROSBAG2, report=None))
    assert set(player.left_out) == {"/test_topic1", "/test_topic2", "/events/write_split",
                                    "/test_service1/_service_event",
                                    "/test_service2/_service_event"}
    assert "test_msgs/msg/Strings is not installed" in player.left_out["/test_topic1"]
    with pytest.raises(UsageError, match="has no topic /nowhere"):
        BagPlayer(_FakeNode(_FakeClock()), open_bag(ROSBAG2, report=None), ["/nowhere"])


class _Receiver:
    """Every message of the played topics, with the publisher's source time (when the player
    sent it: delivery delays do not move it)."""

    def __init__(self, ros) -> None:
        self.got: list[tuple[int, str, bytes]] = []
        for topic, cls, profile in ((CAMERA, Image, qos.CAMERA), (GOAL, Image, qos.LATCHED),
                                    (STATUS, DiagnosticArray, qos.LATCHED)):
            ros.probe.create_subscription(
                cls, topic, lambda data, info, t=topic: self.got.append(
                    (info["source_timestamp"], t, data)), profile, raw=True)


def _play_live(ros, bag, rate=1.0, topics_=None) -> tuple[BagPlayer, list]:
    receiver = _Receiver(ros)
    player = BagPlayer(ros.probe, open_bag(bag), topics_)
    ros.wait_for(lambda: all(p.get_subscription_count() > 0 for p in player.publishers.values()),
                 what="the player's subscribers")
    thread = threading.Thread(target=player.play, args=(rate,))
    thread.start()
    expected = [t for t, _ in PLAN if topics_ is None or t in topics_]
    ros.wait_for(lambda: len(receiver.got) >= len(expected), timeout=30,
                 what="every played message")
    thread.join(timeout=10)
    return player, sorted(receiver.got)


def test_a_played_bag_arrives_whole_in_order_with_its_qos(ros, bag):
    player, got = _play_live(ros, bag)
    assert [t for _, t, _ in got] == [t for t, _ in PLAN]  # sent in the recorded order
    recorded = [m.data for m in open_bag(bag).messages()]
    assert [d for *_, d in got] == recorded  # the recorded bytes
    span = (got[-1][0] - got[0][0]) / 1e9
    assert 1.2 <= span < 1.6  # never early; late by less than the load can make it
    for topic, profile in ((CAMERA, qos.CAMERA), (GOAL, qos.LATCHED)):
        (info,) = ros.probe.get_publishers_info_by_topic(topic)
        assert (info.qos_profile.reliability, info.qos_profile.durability) == (
            profile.reliability, profile.durability), topic
    # latched topics play latched: a subscriber that comes after gets the last goal
    late = ros.listen(Image, GOAL, qos.LATCHED)
    ros.wait_for(lambda: late.msgs, what="the latched goal")
    assert late.msgs[-1] == deserialize_message(recorded[5], Image)


def test_rate_2_halves_the_span_and_topics_filter(ros, bag):
    _, got = _play_live(ros, bag, rate=2.0, topics_=[CAMERA, STATUS])
    assert {t for _, t, _ in got} == {CAMERA, STATUS}
    assert [t for _, t, _ in got] == [t for t, _ in PLAN if t != GOAL]
    span = (got[-1][0] - got[0][0]) / 1e9  # camera 100 ms to camera 1200 ms, at rate 2
    assert 0.55 <= span < 0.95


def test_ha_bag_info_prints_what_ros2_bag_info_prints(bag, capsys):
    assert ha_main(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "" and out[1] == "Files:             small_0.mcap"
    assert out[2].startswith("Bag size:          ") and out[2].endswith(" KiB")
    assert out[3:6] == ["Storage id:        mcap", "ROS Distro:        jazzy",
                        "Duration:          1.200000000s"]
    assert out[6].startswith("Start:             ") and out[6].endswith(
        f"({T0 // 10**9}.000000000)")
    assert out[7].endswith(f"({T0 // 10**9 + 1}.200000000)")
    assert out[8] == "Messages:          9"
    assert out[9] == ("Topic information: Topic: /ha/camera/image | Type: sensor_msgs/msg/Image "
                      "| Count: 4 | Serialization Format: cdr")
    assert out[10].startswith(" " * 19 + "Topic: /ha/goal/image | ")
    assert out[12:] == ["Service:           0", "Service information: "]
    assert ha_main(["bag", "info", "-t", str(bag)]) == 0
    assert capsys.readouterr().out.split() == [CAMERA, GOAL, STATUS]


def test_ha_bag_play_refuses_bad_flags_in_one_line(bag, capsys):
    assert ha_main(["bag", "play", str(bag), "--topics", "/nowhere"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("ha bag: error: ") and "has no topic /nowhere" in line
    for rate, why in (("nan", "must be a finite number"), ("0", "must be in (0.0, 1000.0]")):
        with pytest.raises(SystemExit):  # argparse's own one line: the flag's declared range
            ha_main(["bag", "play", str(bag), "--rate", rate])
        assert why in capsys.readouterr().err.strip().splitlines()[-1]


def test_ha_bag_play_loops_until_ctrl_c_and_ends_cleanly(ros, bag):
    clocks = ros.listen(Clock, "/clock", QoSProfile(depth=1,
                                                   reliability=ReliabilityPolicy.BEST_EFFORT))
    receiver = _Receiver(ros)
    proc = subprocess.Popen([sys.executable, "-c", HA, "bag", "play", str(bag),
                             "--loop", "--rate", "4", "--clock", "--topics", STATUS],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ), stdin=subprocess.DEVNULL,
                            preexec_fn=sigint_default)
    try:  # a second loop's statuses prove the loop; the clock comes too
        ros.wait_for(lambda: len(receiver.got) > 3 and clocks.msgs, timeout=60,
                     what="the played statuses of two loops and /clock")
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert out.splitlines()[0].startswith(f"playing 3 messages on 1 topics of {bag} at rate 4")
    assert out.splitlines()[-1] == "ha bag play: stopped (interrupted)"
    assert "Traceback" not in err
    assert {t for _, t, _ in receiver.got} == {STATUS}
