"""No message can stall the stack: one in-process test per failure found as a ROS user.

Each test sends the bad input, checks that it is refused with its reason logged once (on
/rosout), and that the stack goes on (slot states still flow, episodes still get solved).
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import entities_to_msg, image_to_msg, msg_to_status, stamp_ns
from ha_msgs_py.entities import Entities
from ha_msgs_py.entities_info import EntitiesInfo, entities_info_to_msg

from ros_harness import Rosout, flat_image, perception_node
from stack_helpers import oracle_graph

pytestmark = [pytest.mark.timeout(180), pytest.mark.usefixtures("one_torch_thread")]
ROOT = Path(__file__).resolve().parents[2]


def test_a_frame_stamped_in_the_future_does_not_silence_later_frames(ros, checkpoint):
    log = Rosout(ros)
    node, cam, _, current, _ = perception_node(ros, checkpoint)
    future = (2**31 - 1) * 10**9  # 2038
    cam.publish(flat_image(10, future))
    ros.wait_for(lambda: current.msgs and stamp_ns(current.msgs[-1]) == future,
                 what="the 2038 frame")
    for stamp in (200, 300):
        cam.publish(flat_image(20 + stamp // 100, stamp))
        ros.wait_for(lambda: stamp_ns(current.msgs[-1]) == stamp,
                     what=f"frame {stamp} after the 2038 one")
    cam.publish(flat_image(23, 300))  # a re-publication of the newest frame is still skipped
    cam.publish(flat_image(24, 400))
    ros.wait_for(lambda: stamp_ns(current.msgs[-1]) == 400)
    assert [stamp_ns(m) for m in current.msgs] == [future, 200, 300, 400]
    ros.wait_for(lambda: log.count("stamps went back") == 1, what="the log line")
    assert log.count("stamps went back") == 1  # once, not per frame


def test_a_goal_image_the_sim_refuses_does_not_replace_the_goal_slot_states(ros, checkpoint):
    log = Rosout(ros)
    node, cam, goal, current, goals = perception_node(ros, checkpoint, image_size=64)
    goal.publish(flat_image(30, 10))
    ros.wait_for(lambda: goals.msgs, what="goal slot states")
    refused = "goal image refused: image is 32x32, expected 64x64"
    for stamp in (20, 21):  # the sim bridge refuses these too ("expected 64x64")
        goal.publish(flat_image(31, stamp, size=32))
        ros.wait_for(lambda: node.dropped + log.count(refused) >= 1, what="the bad goal handled")
    cam.publish(flat_image(40, 50, size=16))
    ros.wait_for(lambda: log.count("camera image refused: image is 16x16, expected 64x64") == 1)
    cam.publish(flat_image(41, 51))
    ros.wait_for(lambda: current.msgs and stamp_ns(current.msgs[-1]) == 51,
                 what="a good frame after bad ones")
    assert [stamp_ns(m) for m in goals.msgs] == [10]
    assert log.count(refused) == 1
    goal.publish(flat_image(32, 30))
    ros.wait_for(lambda: stamp_ns(goals.msgs[-1]) == 30, what="the next good goal")


def test_image_size_minus_1_resizes_any_square_and_refuses_non_squares(ros, checkpoint):
    log = Rosout(ros)
    node, cam, _, current, _ = perception_node(ros, checkpoint, image_size=-1)
    cam.publish(image_to_msg(np.zeros((1, 4096, 3), np.uint8), 5))
    ros.wait_for(lambda: log.count("1x4096") == 1, what="the refusal of a non-square frame")
    cam.publish(flat_image(1, 6, size=48))
    # the first encode of a process is cold (30 s allows for a loaded 2-core machine)
    ros.wait_for(lambda: current.msgs and stamp_ns(current.msgs[-1]) == 6, 30.0,
                 "the resized frame's slot states")
    assert [stamp_ns(m) for m in current.msgs] == [6]
    ros.wait_for(lambda: log.count("resized") == 1 and log.count("1x4096") == 1,
                 what="the resize log line")


def test_perception_announces_what_makes_its_slot_states(ros, checkpoint):
    from ha_msgs_py.entities_info import msg_to_entities_info
    from ha_perception.checkpoint import weights_fingerprint

    info = ros.listen(String, topics.ENTITIES_INFO, qos.LATCHED)
    perception_node(ros, checkpoint)
    ros.wait_for(lambda: info.msgs, what="entities info")
    got = msg_to_entities_info(info.msgs[-1])
    assert (got.source, got.checkpoint, got.s_dim) == ("dslate", weights_fingerprint(checkpoint),
                                                       4)


# ---- the planner against a live oracle sim bridge -----------------------------------------------
def _stack(ros, **planner):
    from ha_planner.node import PlannerNode
    from ha_sim_bridge.node import SimBridgeNode

    sim = ros.add(SimBridgeNode(context=ros.context, parameter_overrides=[
        Parameter("entities", value="oracle"), Parameter("objects", value=4),
        Parameter("autostart", value=False), Parameter("republish_period", value=0.0)]))
    params = {"graph": str(oracle_graph()), "entities": "oracle", "mode": "auto"} | planner
    planner_node = ros.add(PlannerNode(context=ros.context,
                                       parameter_overrides=[Parameter(
                                           k, value=v) for k, v in params.items()]))
    status = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
    return sim, planner_node, status


def _solve(ros, status, episode: int) -> None:
    """Reset and wait until the episode is solved."""
    ros.call(Trigger, topics.RESET_SERVICE)

    def solved():
        if not status.msgs:
            return False
        s = msg_to_status(status.msgs[-1])
        return s.episode == episode and s.terminated
    ros.wait_for(solved, timeout=60, what=f"episode {episode} solved")


def test_the_defaults_agree_and_a_foreign_source_is_refused(ros):
    from ha_planner.node import PARAMS as PLANNER
    from ha_sim_bridge.node import PARAMS as SIM

    assert SIM["entities"].default == PLANNER["entities"].default == "dslate"
    log = Rosout(ros)
    sim, planner, status = _stack(ros)
    _solve(ros, status, 0)
    info = ros.probe.create_publisher(String, topics.ENTITIES_INFO, qos.LATCHED)
    ros.wait_for(lambda: info.get_subscription_count(), what="info subscriber")
    info.publish(entities_info_to_msg(EntitiesInfo("dslate", 64, 4, 1024, "0123abcd4567",
                                                   "elsewhere")))
    ros.wait_for(lambda: planner.session.info is not None
                 and planner.session.info.source == "dslate", what="the foreign info")
    bogus = Entities(np.zeros((5, 11), np.float32), np.zeros((5, 4), np.float32),
                     np.zeros((5, 256), np.float32))
    cur = ros.probe.create_publisher(PointCloud2, topics.CURRENT_ENTITIES, qos.LATCHED)
    ros.wait_for(lambda: cur.get_subscription_count())
    cur.publish(entities_to_msg(bogus, 1))
    reason = ("current slot states refused: slot states come from dslate, but this planner plans "
              "on oracle entities")
    ros.wait_for(lambda: log.count(reason) >= 1, what="the refusal")
    _solve(ros, status, 1)  # the reset re-announces the oracle, and the episode is solved
    assert log.count(reason) == 1


@pytest.mark.parametrize("width, announce, reason", [
    ({"attn": 100}, False, "(Dz, Ds, N) = (11, 2, 100), but oracle announced (11, 2, 256)"),
    ({"z": 5}, False, "(Dz, Ds, N) = (5, 2, 256), but oracle announced (11, 2, 256)"),
    # announced, still not the graph's
    ({"attn": 100}, True, "attn of width 100, but the graph's nodes have 256"),
])
def test_slot_states_of_the_wrong_width_are_refused_with_a_reason(ros, width, announce, reason):
    log = Rosout(ros)
    sim, planner, status = _stack(ros, mode="service")
    ros.call(Trigger, topics.RESET_SERVICE)
    ros.wait_for(lambda: status.msgs, what="status")
    ok = ros.call_until(Trigger, topics.SELECT_ACTION_SERVICE, lambda a: a.success)
    dims = {"z": 11, "s": 2, "attn": 256} | width
    bad = Entities(*(np.zeros((5, dims[k]), np.float32) for k in ("z", "s", "attn")))
    if announce:
        info = ros.probe.create_publisher(String, topics.ENTITIES_INFO, qos.LATCHED)
        ros.wait_for(lambda: info.get_subscription_count())
        info.publish(entities_info_to_msg(EntitiesInfo("oracle", dims["z"], dims["s"],
                                                       dims["attn"])))
        ros.wait_for(lambda: planner.session.info.num_tokens == dims["attn"],
                     what="the announcement")
    pub = ros.probe.create_publisher(PointCloud2, topics.CURRENT_ENTITIES, qos.LATCHED)
    ros.wait_for(lambda: pub.get_subscription_count())
    for stamp in (7, 8):
        pub.publish(entities_to_msg(bad, stamp))
    ros.wait_for(lambda: log.count(reason) >= 1, what="the refusal")
    again = ros.call(Trigger, topics.SELECT_ACTION_SERVICE)
    assert "XA and XB" not in again.message
    # the source itself announced other widths: the pair it made before is dropped too
    if announce:
        assert not again.success and "waiting" in again.message
        assert log.count("current slot states dropped") == 1
    else:  # a stray message: the planner still plans on the last good pair
        assert again.success
        assert (json.loads(again.message)["observation_stamp_ns"]
                == json.loads(ok.message)["observation_stamp_ns"])
    assert log.count(reason) == 1
    planner.set_parameters([Parameter("mode", value="auto")])
    _solve(ros, status, 1)  # the next reset announces the oracle again


def test_switching_to_auto_mid_episode_acts_at_once(ros):
    sim, planner, status = _stack(ros, mode="service")
    actions = ros.listen(PoseArray, topics.ACTION, qos.ACTION)
    ros.call(Trigger, topics.RESET_SERVICE)
    ros.call_until(Trigger, topics.SELECT_ACTION_SERVICE, lambda a: a.success)  # the pair is there
    assert not actions.msgs
    assert planner.set_parameters([Parameter("mode", value="auto")])[0].successful is True
    ros.wait_for(lambda: actions.msgs, timeout=5, what="an action without a new observation")

    def solved():
        s = msg_to_status(status.msgs[-1])
        return s.episode == 0 and s.terminated
    ros.wait_for(solved, timeout=60, what="the episode solved in auto mode")


def test_every_parameter_has_a_description_and_ranges_are_enforced(ros, checkpoint):
    from ha_planner.node import PlannerNode
    from ha_sim_bridge.node import SimBridgeNode

    perception, *_ = perception_node(ros, checkpoint)
    sim = ros.add(SimBridgeNode(context=ros.context,
                                parameter_overrides=[Parameter("autostart", value=False)]))
    planner = ros.add(PlannerNode(context=ros.context, parameter_overrides=[
        Parameter("graph", value=str(oracle_graph())), Parameter("entities", value="oracle")]))
    for node in (perception, sim, planner):
        names = [n for n in node.list_parameters([], 0).names if n != "use_sim_time"]
        assert len(names) >= 6, names  # every node has its own parameters to describe
        for d in node.describe_parameters(names):
            assert d.description, f"{node.get_name()}.{d.name} has no description"
    objects = sim.describe_parameters(["objects"])[0]
    assert objects.integer_range[0].from_value == 1
    refused = sim.set_parameters([Parameter("objects", value=0)])[0]
    assert not refused.successful and "objects" in refused.reason
    assert "one of" in planner.describe_parameters(["mode"])[0].additional_constraints


def test_a_new_camera_subscriber_gets_the_image_at_once(ros):
    from ha_sim_bridge.node import SimBridgeNode

    ros.add(SimBridgeNode(context=ros.context,
                          parameter_overrides=[Parameter("republish_period", value=0.0)]))
    status = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
    ros.wait_for(lambda: status.msgs, what="the first task")
    images = ros.listen(Image, topics.CAMERA_IMAGE, qos.CAMERA)  # joins after the image went out
    ros.wait_for(lambda: images.msgs, timeout=5,
                 what="the image re-sent on matching (no timer runs)")


def test_submit_goal_reaches_a_namespaced_stack(ros, tmp_path):
    import imageio.v3 as iio

    from ha_sim_bridge.node import SimBridgeNode

    sim = ros.add(SimBridgeNode(context=ros.context, namespace="cell1"))
    status = ros.listen(DiagnosticArray, "/cell1/" + topics.EPISODE_STATUS, qos.LATCHED)
    ros.wait_for(lambda: status.msgs, what="the namespaced sim")
    goal = tmp_path / "goal.png"
    iio.imwrite(goal, sim.session.goal_image)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "submit_goal.py"), str(goal),
                             "--timeout", "30",
                             "--ros-args", "-r", "__ns:=/cell1"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        ros.wait_for(lambda: proc.poll() is not None, timeout=60, what="submit_goal to finish")
    finally:
        if proc.poll() is None:
            proc.kill()
    out, err = proc.communicate()
    assert proc.returncode == 0, err[-2000:]
    assert "adopted" in out
    assert msg_to_status(status.msgs[-1]).goal_source == "external"


def _shipped(env: str = "block-rearrange") -> bool:
    from ha_perception.api import default_checkpoint
    from ha_planner.shipped import default_graph_dir

    return default_graph_dir(env, "dslate").is_dir() and default_checkpoint(env).is_dir()


@pytest.mark.skipif(not _shipped(),
                    reason="no shipped dSLATE checkpoint and graph for block-rearrange")
def test_the_dslate_stack_solves_episodes_after_a_2038_frame_and_a_refused_goal(ros):
    """The whole learned stack on its defaults: the bad inputs are refused and episodes still end
    solved."""
    from ha_perception.node import PerceptionNode
    from ha_planner.node import PlannerNode
    from ha_sim_bridge.node import SimBridgeNode

    log = Rosout(ros)
    ros.add(SimBridgeNode(context=ros.context, parameter_overrides=[
        Parameter("objects", value=4), Parameter("autostart", value=False),
        Parameter("seed", value=3)]))
    ros.add(PerceptionNode(context=ros.context))
    ros.add(PlannerNode(context=ros.context,
                        parameter_overrides=[Parameter("mode", value="auto")]))
    status = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
    cam = ros.probe.create_publisher(Image, topics.CAMERA_IMAGE, qos.CAMERA)
    goal = ros.probe.create_publisher(Image, topics.GOAL_IMAGE, qos.LATCHED)
    ros.wait_for(lambda: cam.get_subscription_count() and goal.get_subscription_count(),
                 what="perception")
    cam.publish(flat_image(10, (2**31 - 1) * 10**9))
    goal.publish(flat_image(11, 5, size=32))
    ros.wait_for(lambda: log.count("goal image refused") == 1, what="the refused goal")
    solved = []
    for episode in (0, 1):
        _solve(ros, status, episode)
        solved.append(msg_to_status(status.msgs[-1]).fractional_success)
    assert solved == [1.0, 1.0]


def test_a_stock_volatile_goal_publisher_puts_no_qos_warning_in_perceptions_log(ros, checkpoint):
    """``ros2 topic pub /ha/goal/image ...`` offers VOLATILE: it cannot match perception's latched
    goal subscription, which is no fault (the sim bridge re-publishes adopted goals latched), so
    perception says so once as info instead of rclpy's incompatible-QoS warning."""
    log = Rosout(ros)
    perception_node(ros, checkpoint)
    stock = ros.probe.create_publisher(Image, topics.GOAL_IMAGE, 10)  # ros2 topic pub's default
    ros.wait_for(lambda: log.count("a goal publisher offers a QoS"), timeout=20,
                 what="perception's note on the volatile goal publisher")
    assert stock.get_subscription_count() == 0
    # (the publisher's own side warns that it cannot reach perception: that is the user's line)
    assert log.count("incompatible QoS", node="perception") == 0
    assert [m.level for m in log.lines if "a goal publisher offers" in m.msg] == [Log.INFO]
