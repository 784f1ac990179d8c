"""The stack as ROS users drive it (issues #27, #28): a goal from a default-QoS publisher that
publishes once, no action before an episode or after it ended, and no action re-sent after the
sim reported that it changed nothing."""
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, PointCloud2
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import entities_to_msg, image_to_msg, msg_to_action, msg_to_status, stamp_ns
from ha_msgs_py.envs import NO_EFFECT_STATUSES

from node_doubles import untrained_checkpoint
from stack_helpers import oracle_graph

pytestmark = [pytest.mark.timeout(240), pytest.mark.usefixtures("one_torch_thread")]


def _sim(ros, **params):
    from ha_sim_bridge.node import SimBridgeNode

    params = {"republish_period": 0.0} | params
    return ros.add(SimBridgeNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()]))


def _planner(ros, **params):
    from ha_planner.node import PlannerNode

    params = {"graph": str(oracle_graph()), "entities": "oracle"} | params
    return ros.add(PlannerNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()]))


def _last(listener):
    return msg_to_status(listener.msgs[-1]) if listener.msgs else None


def test_no_action_for_slot_states_of_an_earlier_run_before_any_reset_nor_after_the_end(ros):
    from ha_sim_bridge.envs import make_env
    from ha_sim_bridge.oracle import current_entities, goal_entities

    env = make_env("block-rearrange", num_objects=5)
    _, info = env.reset(seed=1)
    env.close()
    # latched slot states of an earlier run are still there when the sim starts without a task
    cur = ros.probe.create_publisher(PointCloud2, topics.CURRENT_ENTITIES, qos.LATCHED)
    goal = ros.probe.create_publisher(PointCloud2, topics.GOAL_ENTITIES, qos.LATCHED)
    cur.publish(entities_to_msg(current_entities(info), 20))
    goal.publish(entities_to_msg(goal_entities(info), 10))
    _sim(ros, objects=5, entities="oracle", autostart=False)
    planner = _planner(ros)
    ros.wait_for(lambda: planner.session.status is not None and planner.session.goal is not None
                 and planner.session.current is not None, what="the latched messages")
    answer = ros.call(Trigger, topics.SELECT_ACTION_SERVICE)
    assert (answer.success, answer.message) == (
        False, "no episode yet: the sim bridge waits for a reset (ha/reset)")
    # a real episode, solved in auto mode, then asked again
    ros.probe.destroy_publisher(cur)
    ros.probe.destroy_publisher(goal)
    status = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
    assert planner.set_parameters([Parameter("mode", value="auto")])[0].successful
    assert ros.call(Trigger, topics.RESET_SERVICE).success
    ros.wait_for(lambda: _last(status) and _last(status).episode == 0 and _last(status).done,
                 timeout=60, what="episode 0 ends")
    end = _last(status)
    assert end.terminated
    answer = ros.call(Trigger, topics.SELECT_ACTION_SERVICE)
    assert (answer.success, answer.message) == (
        False, f"episode 0 is over (solved, step {end.step}); reset for a new task")


def test_a_goal_published_once_with_default_qos_reaches_sim_and_perception(ros, tmp_path):
    """`ros2 topic pub --once` offers VOLATILE: the sim bridge takes it, stamps the zero stamp on
    receipt and latches it; perception (and one started later) encode that goal."""
    from ha_perception.node import PerceptionNode

    checkpoint = untrained_checkpoint(tmp_path)
    sim = _sim(ros, objects=3)
    ros.add(PerceptionNode(context=ros.context,
                           parameter_overrides=[Parameter("checkpoint", value=str(checkpoint))]))
    status = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
    goals = ros.listen(PointCloud2, topics.GOAL_ENTITIES, qos.LATCHED)
    ros.wait_for(lambda: _last(status) and _last(status).episode == 0, what="the first task")
    pub = ros.probe.create_publisher(Image, topics.GOAL_IMAGE, 10)  # rclpy's default QoS
    ros.wait_for(lambda: pub.get_subscription_count() >= 1, what="a volatile goal subscriber")
    image = np.full((64, 64, 3), 90, np.uint8)
    pub.publish(image_to_msg(image, 0))  # once, stamp 0 (`ros2 topic pub` without header: auto)
    ros.wait_for(lambda: _last(status).goal_source == "external", what="the goal adopted")
    adopted = _last(status)
    pub.publish(image_to_msg(image, 0))  # the same goal again (`ros2 topic pub --rate`): ignored
    ros.wait_for(lambda: pub.wait_for_all_acked(Duration(seconds=0)), what="the repeat taken")
    ros.probe.destroy_publisher(pub)  # and gone
    assert adopted.episode == 1 and adopted.goal_stamp_ns > 0
    assert np.array_equal(sim.session.goal_image, image)
    ros.wait_for(lambda: any(stamp_ns(m) == adopted.goal_stamp_ns for m in goals.msgs),
                 what="perception's goal slot states of the adopted goal")
    # late joiners get the adopted goal latched: a listener, and a perception node started now
    late = ros.listen(Image, topics.GOAL_IMAGE, qos.LATCHED)
    ros.wait_for(lambda: late.msgs, what="the latched goal")
    assert stamp_ns(late.msgs[-1]) == adopted.goal_stamp_ns
    for node in [n for n in ros.nodes if isinstance(n, PerceptionNode)]:
        ros.remove(node)
    restarted = ros.listen(PointCloud2, topics.GOAL_ENTITIES, qos.LATCHED)
    ros.add(PerceptionNode(context=ros.context,
                           parameter_overrides=[Parameter("checkpoint", value=str(checkpoint))]))
    ros.wait_for(lambda: any(stamp_ns(m) == adopted.goal_stamp_ns for m in restarted.msgs),
                 what="the restarted perception encodes the adopted goal")
    assert _last(status).episode == 1  # the latched copies started no other episode


def _run(ros, avoid: bool, episodes: int = 2):
    """(action, status it was chosen on) of every action of a crowded oracle stack in auto mode."""
    _sim(ros, objects=10, entities="oracle", seed=0, autostart=False)
    _planner(ros, mode="auto", avoid_no_ops=avoid)
    status = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
    actions = ros.listen(PoseArray, topics.ACTION, qos.ACTION)
    for episode in range(episodes):
        assert ros.call(Trigger, topics.RESET_SERVICE).success
        ros.wait_for(lambda: _last(status) and _last(status).episode == episode
                     and _last(status).done, timeout=90, what=f"episode {episode} ends")
    by_obs = {s.observation_stamp_ns: s for s in map(msg_to_status, status.msgs)}
    return [(msg_to_action(m), by_obs[stamp_ns(m)]) for m in actions.msgs]


def _repeats(sent) -> tuple[int, int]:
    """(actions chosen after a no-op, of them the no-op action again)."""
    after = repeated = 0
    for (before, _), (action, chosen_on) in zip(sent, sent[1:]):
        if chosen_on.action_status in NO_EFFECT_STATUSES and chosen_on.step > 0:
            after += 1
            repeated += bool(np.allclose(action, before, atol=1e-5))
    return after, repeated


def test_the_node_does_not_send_again_an_action_that_changed_nothing(ros):
    after, repeated = _repeats(_run(ros, avoid=True))
    assert after > 0 and repeated == 0


def test_without_the_option_the_published_alg2_repeats_them(ros):
    """What the node's default avoids (and what ha eval keeps: the paper's Alg. 2)."""
    after, repeated = _repeats(_run(ros, avoid=False))
    assert repeated > 0
