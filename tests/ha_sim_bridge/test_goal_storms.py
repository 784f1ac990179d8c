"""Goal storms (issue #40): the sim bridge adopts each external goal once and never its own
latched re-publication of one, so that two goals back to back, a goal then ``ha/reset`` at once,
or a 100 Hz goal stream end with the last goal adopted and a reset that works.

"A reset that works" is measured by two resets in a row: the second is exactly one episode after
the first (a bridge adopting its own goals again would run hundreds of episodes in between)."""
import json
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import image_to_msg, msg_to_status
from ha_sim_bridge.node import SimBridgeNode

pytestmark = pytest.mark.timeout(120)


def _picture(i: int) -> np.ndarray:
    """A distinct 64 px goal picture per ``i`` < 256."""
    return np.full((64, 64, 3), i, np.uint8)


def _goal(i: int) -> Image:
    """:func:`_picture` ``i``, stamped 0 (``ros2 topic pub`` without a stamp)."""
    return image_to_msg(_picture(i), 0)


@pytest.fixture
def sim(ros):
    """A sim bridge of 3 objects with its first task, and a volatile goal publisher matched to it
    (``ros2 topic pub``'s default QoS)."""
    node = ros.add(SimBridgeNode(context=ros.context, parameter_overrides=[
        Parameter("objects", value=3), Parameter("republish_period", value=0.0)]))
    node.goals_out = ros.probe.create_publisher(Image, topics.GOAL_IMAGE, qos.DEFAULT)
    node.status = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
    ros.wait_for(lambda: node.goals_out.get_subscription_count() and node.status.msgs,
                 what="matching")
    return node


def _reset(ros) -> int:
    answer = ros.call(Trigger, topics.RESET_SERVICE)
    assert answer.success, answer.message
    return json.loads(answer.message)["episode"]


def _resets_work(ros, sim) -> None:
    """Two resets in a row are one episode apart, and the task's goal runs after them."""
    first = _reset(ros)
    assert _reset(ros) == first + 1
    ros.wait_for(lambda: msg_to_status(sim.status.msgs[-1]).episode == first + 1,
                 what="the second reset's status")
    # the bridge's own re-publications that were still on their way are ignored too
    ros.wait_for(lambda: sim.count_publishers(topics.GOAL_IMAGE) >= 1, what="the goal publisher")
    assert _reset(ros) == first + 2
    last = msg_to_status(sim.status.msgs[-1])
    assert last.goal_source == "task" and sim.session.episode == first + 2


def _adopted(sim, i: int) -> bool:
    s = sim.session
    return s.goal_source == "external" and np.array_equal(s.goal_image, _picture(i))


def test_two_goals_back_to_back_are_adopted_once_each(ros, sim):
    start = sim.session.episode
    for i in (1, 2):
        sim.goals_out.publish(_goal(i))
    ros.wait_for(lambda: _adopted(sim, 2), what="the second goal")
    # a round trip: the bridge answers a reset only after the goals it has taken
    episode = _reset(ros)
    assert episode == start + 3, f"{episode - start - 1} goals adopted, not 2"
    _resets_work(ros, sim)


def test_a_goal_then_a_reset_at_once_leaves_the_reset_in_force(ros, sim):
    """The reset comes between the goal's adoption and the arrival of the bridge's own
    re-publication of it: the callbacks run in that order here (on the wire it is a race)."""
    someone = {"source_timestamp": 1, "publication_sequence_number": 1}  # another writer's sample
    sim._on_goal(_goal(1), someone)
    assert _adopted(sim, 1)
    sim.reset_task()
    ros.wait_for(lambda: msg_to_status(sim.status.msgs[-1]).goal_source == "task",
                 what="the reset's status")
    _resets_work(ros, sim)


def test_a_100_hz_goal_stream_ends_with_its_last_goal_adopted(ros, sim, capfd):
    """... and the log holds a line a second of the stream, not one per goal."""
    sent, began = [], time.monotonic()

    def send() -> None:
        if len(sent) < 100:
            sent.append(len(sent) + 1)
            sim.goals_out.publish(_goal(sent[-1]))

    timer = ros.probe.create_timer(0.01, send)
    ros.wait_for(lambda: len(sent) == 100, timeout=60, what="100 goals sent")
    ros.probe.destroy_timer(timer)
    ros.wait_for(lambda: _adopted(sim, 100), what="the last goal adopted")
    lines = capfd.readouterr().err.count("external goal adopted")
    assert 1 <= lines <= time.monotonic() - began + 1, lines
    before = sim.session.episode
    assert _reset(ros) == before + 1
    _resets_work(ros, sim)


def test_own_writes_are_told_apart_by_sequence_number_and_write_time():
    from ha_sim_bridge.own_writes import OwnWrites

    class Publisher:
        def publish(self, msg):
            self.at = time.time_ns()

    publisher = Publisher()
    own = OwnWrites(publisher, keep=2)
    own.publish("a")
    first = publisher.at
    assert own.is_own({"publication_sequence_number": 1, "source_timestamp": first})
    # another writer's first sample, or one written at another time, is not ours
    assert not own.is_own({"publication_sequence_number": 2, "source_timestamp": first})
    assert not own.is_own({"publication_sequence_number": 1, "source_timestamp": first - 10**6})
    # a middleware without sequence numbers: the write's time alone
    assert own.is_own({"publication_sequence_number": None, "source_timestamp": first})
    own.publish("b")
    own.publish("c")  # keep=2: the first write is forgotten
    assert not own.is_own({"publication_sequence_number": 1, "source_timestamp": first})
    assert own.is_own({"publication_sequence_number": 3, "source_timestamp": publisher.at})
