"""sim_bridge node in process: images, latched goal, actions (good and bad), reset, external goal,
oracle."""
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, PointCloud2
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import (
    action_to_msg,
    image_to_msg,
    msg_to_entities,
    msg_to_image,
    msg_to_status,
    stamp_ns,
)
from ha_sim_bridge.node import SimBridgeNode

pytestmark = pytest.mark.timeout(120)


def _params(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


def _start(ros, **params):
    sim = ros.add(SimBridgeNode(context=ros.context, parameter_overrides=_params(**params)))
    cams = ros.listen(Image, topics.CAMERA_IMAGE, qos.CAMERA)
    status = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
    return sim, cams, status


def _last_status(status):
    return msg_to_status(status.msgs[-1])


def test_publishes_latched_goal_and_executes_actions(ros):
    sim, cams, status = _start(ros, objects=3, seed=1)
    ros.wait_for(lambda: status.msgs, what="latched status")
    # a late subscriber still gets the goal
    goals = ros.listen(Image, topics.GOAL_IMAGE, qos.LATCHED)
    ros.wait_for(lambda: goals.msgs, what="latched goal")
    goal = msg_to_image(goals.msgs[0], expected_size=(64, 64))
    assert np.array_equal(goal, sim.session.goal_image)
    first = _last_status(status)
    assert (first.episode, first.step, first.goal_source,
            first.num_constraints) == (0, 0, "task", 3)
    assert first.goal_stamp_ns == stamp_ns(goals.msgs[0])

    pub = ros.probe.create_publisher(PoseArray, topics.ACTION, qos.ACTION)
    ros.wait_for(lambda: pub.get_subscription_count() > 0, what="action subscriber")
    for step in range(1, 4):
        obs_stamp = sim.session.observation_stamp
        pub.publish(action_to_msg(sim.session.env.oracle_action(), obs_stamp))
        ros.wait_for(lambda: _last_status(status).step == step, what=f"step {step}")
        ros.wait_for(lambda: cams.msgs
                     and stamp_ns(cams.msgs[-1]) == sim.session.observation_stamp,
                     what="new camera image")
        assert stamp_ns(cams.msgs[-1]) > obs_stamp
    done = _last_status(status)
    assert done.terminated and done.fractional_success == 1.0 and done.satisfied == (0, 1, 2)


@pytest.mark.parametrize("make, reason", [
    (lambda s, a: _nan(action_to_msg(a, s)), "non-finite"),
    (lambda s, a: action_to_msg(np.r_[a[:3], 1.0, 0.0, 0.0], s), "off the workspace"),
    (lambda s, a: action_to_msg(np.r_[5.0, 0.0, 0.04, 0.0, 0.0, 0.0], s), "off the workspace"),
    (lambda s, a: action_to_msg(a, s, frame_id="world"), "frame"),
    (lambda s, a: action_to_msg(a, s - 1), "stale"),
    (lambda s, a: _one_pose(action_to_msg(a, s)), "exactly 2"),
])
def test_bad_actions_are_rejected_and_node_goes_on(ros, make, reason):
    sim, cams, status = _start(ros, objects=2)
    ros.wait_for(lambda: status.msgs)
    pub = ros.probe.create_publisher(PoseArray, topics.ACTION, qos.ACTION)
    ros.wait_for(lambda: pub.get_subscription_count() > 0)
    stamp, action = sim.session.observation_stamp, sim.session.env.oracle_action()
    pub.publish(make(stamp, action))
    ros.wait_for(lambda: _last_status(status).action_status.startswith("rejected"),
                 what="rejection")
    rejected = _last_status(status)
    assert reason in rejected.action_status and rejected.step == 0
    assert sim.session.observation_stamp == stamp  # nothing moved, no new observation
    pub.publish(action_to_msg(action, stamp))  # the next good action still works
    ros.wait_for(lambda: _last_status(status).action_status == "moved", what="good action")


def _nan(msg):
    msg.poses[1].position.y = float("nan")
    return msg


def _one_pose(msg):
    msg.poses.pop()
    return msg


def test_reset_service_and_parameters(ros):
    sim, cams, status = _start(ros, objects=2)
    ros.wait_for(lambda: status.msgs)
    bad = sim.set_parameters(_params(objects=0))[0]
    assert bad.successful is False and "objects" in bad.reason
    assert sim.set_parameters(_params(objects=4))[0].successful is True
    answer = ros.call(Trigger, topics.RESET_SERVICE)
    assert answer.success and '"objects": 4' in answer.message
    ros.wait_for(lambda: _last_status(status).episode == 1, what="episode 1")
    assert len(sim.session.info["colors"]) == 4
    # inside the declared range, but more than block-rearrange holds: refused at once, the
    # running config goes on (issue #28: it used to be accepted, then every reset failed)
    bad = sim.set_parameters(_params(objects=17))[0]
    assert bad.successful is False
    assert bad.reason == "objects: block-rearrange holds 1..15 objects, got 17"
    assert sim.get_parameter("objects").value == 4 and sim.config.objects == 4
    assert ros.call(Trigger, topics.RESET_SERVICE).success
    assert len(sim.session.info["colors"]) == 4
    assert sim.set_parameters(_params(objects=3))[0].successful is True  # the node goes on
    assert ros.call(Trigger, topics.RESET_SERVICE).success
    assert len(sim.session.info["colors"]) == 3


def test_external_goal_drives_episode(ros):
    sim, cams, status = _start(ros, objects=3)
    ros.wait_for(lambda: status.msgs)
    pub = ros.probe.create_publisher(Image, topics.GOAL_IMAGE, qos.LATCHED)
    ros.wait_for(lambda: pub.get_subscription_count() > 0)
    pub.publish(image_to_msg(np.zeros((32, 32, 3), np.uint8), 5))  # wrong size: refused
    obs_before = sim.session.observation_stamp
    goal = np.full((64, 64, 3), 200, np.uint8)
    stamp = ros.probe.get_clock().now().nanoseconds
    pub.publish(image_to_msg(goal, stamp))
    ros.wait_for(lambda: _last_status(status).goal_source == "external", what="external goal")
    ext = _last_status(status)
    assert (ext.goal_stamp_ns == stamp and ext.num_constraints is None
            and ext.fractional_success is None)
    assert ext.observation_stamp_ns > obs_before and ext.episode == 1
    assert np.array_equal(sim.session.goal_image, goal)


def test_oracle_mode_publishes_ground_truth_entities(ros):
    with pytest.raises(ValueError, match="num_slots"):
        SimBridgeNode(context=ros.context,
                      parameter_overrides=_params(objects=5, num_slots=5, entities="oracle"))
    sim, cams, status = _start(ros, objects=3, entities="oracle", num_slots=6)
    current = ros.listen(PointCloud2, topics.CURRENT_ENTITIES, qos.LATCHED)
    goal = ros.listen(PointCloud2, topics.GOAL_ENTITIES, qos.LATCHED)
    ros.wait_for(lambda: current.msgs and goal.msgs and cams.msgs, what="entities")
    assert stamp_ns(current.msgs[-1]) == sim.session.observation_stamp == stamp_ns(cams.msgs[-1])
    assert stamp_ns(goal.msgs[-1]) == sim.session.goal_stamp
    ent = msg_to_entities(current.msgs[-1])
    assert ent.z.shape[0] == 6 and int(ent.present().sum()) == 4
    bad = sim.set_parameters(_params(num_slots=3))[0]  # more objects than slots
    assert bad.successful is False and "num_slots" in bad.reason
    pub = ros.probe.create_publisher(Image, topics.GOAL_IMAGE, qos.LATCHED)
    pub.publish(image_to_msg(np.zeros((64, 64, 3), np.uint8), 5))  # no ground truth: refused
    with pytest.raises(ValueError, match="oracle"):
        sim.session.adopt_goal(5, 6, np.zeros((64, 64, 3), np.uint8))
    assert ros.call(Trigger, topics.RESET_SERVICE).success
    ros.wait_for(lambda: _last_status(status).episode == 1)
    assert _last_status(status).goal_source == "task"


def test_session_external_goal_ends_at_its_horizon():
    import itertools

    from ha_sim_bridge.node_params import SimBridgeConfig
    from ha_sim_bridge.session import SimSession

    clock = itertools.count(1).__next__
    session = SimSession(SimBridgeConfig(objects=2, horizon_factor=1.5))
    session.reset(clock)
    session.adopt_goal(clock(), clock(), np.zeros((64, 64, 3), np.uint8))
    steps = 0
    while not session.done:
        session.execute(session.env.oracle_action(), session.observation_stamp, clock)
        steps += 1
    fields = session.status_fields()
    assert steps == 3 and fields["truncated"] and not fields["terminated"]  # ceil(1.5 * 2) steps
    assert "fractional_success" not in fields and fields["goal_source"] == "external"
    with pytest.raises(ValueError, match="over"):
        session.check(session.env.oracle_action(), session.observation_stamp)
    session.close()


def test_republish_period_takes_effect_at_once_and_zero_stops_it(ros):
    sim, cams, status = _start(ros, objects=2, republish_period=0.0)
    ros.wait_for(lambda: status.msgs and cams.msgs, what="first image")
    assert sim.republish_timer is None  # 0: never re-published
    stamp = sim.session.observation_stamp
    assert sim.set_parameters(_params(republish_period=0.02))[0].successful is True
    assert sim.republish_timer is not None and sim.republish_timer.timer_period_ns == 20_000_000
    seen = len(cams.msgs)
    ros.wait_for(lambda: len(cams.msgs) >= seen + 3, what="re-published images")
    assert {stamp_ns(m) for m in cams.msgs[seen:]} == {stamp}  # the same image, the same stamp
    assert sim.set_parameters(_params(republish_period=0.0))[0].successful is True
    assert sim.republish_timer is None and sim.config.republish_period == 0.0


def test_the_slot_state_topics_are_advertised_only_with_oracle_entities(ros):
    """Issue #27: with dslate entities perception publishes the slot states; the sim bridge
    advertised the same topics too. With oracle entities each slot's x, y are its state's x-y."""
    sim, cams, status = _start(ros, objects=3)
    ros.wait_for(lambda: status.msgs, what="the first task")
    slot_topics = (topics.CURRENT_ENTITIES, topics.GOAL_ENTITIES, topics.ENTITIES_INFO)

    def advertised():
        names = {t for t, _ in sim.get_publisher_names_and_types_by_node("sim_bridge", "/")}
        return sorted(t for t in slot_topics if "/" + t in names)

    assert advertised() == [] and sim.oracle_publishers is None
    assert sim.set_parameters(_params(entities="oracle"))[0].successful
    current = ros.listen(PointCloud2, topics.CURRENT_ENTITIES, qos.LATCHED)
    assert ros.call(Trigger, topics.RESET_SERVICE).success  # takes effect at the reset
    ros.wait_for(lambda: current.msgs, what="oracle slot states")
    assert advertised() == sorted(slot_topics)
    ent = msg_to_entities(current.msgs[-1])
    table = np.frombuffer(current.msgs[-1].data, "<f4").reshape(ent.num_slots, -1)
    assert [f.name for f in current.msgs[-1].fields][:3] == ["x", "y", "z"]
    assert np.allclose(table[:, :2], ent.s[:, :2]) and np.all(table[:, 2] == 0)
    assert sim.set_parameters(_params(entities="dslate"))[0].successful
    assert ros.call(Trigger, topics.RESET_SERVICE).success
    ros.wait_for(lambda: advertised() == [], what="the slot-state publishers gone")


def test_session_builds_a_new_worlds_env_when_reconfigured_and_uses_it_at_the_reset():
    from itertools import count

    from ha_msgs_py.errors import UsageError
    from ha_sim_bridge.node_params import SimBridgeConfig
    from ha_sim_bridge.session import SimSession

    clock = count(1).__next__
    session = SimSession(SimBridgeConfig(objects=3))
    try:
        session.reset(clock)
        running = session.env
        session.reconfigure(SimBridgeConfig(objects=5))  # a new world: built now
        built = session.next_env
        assert built is not None and built is not running and built.num_objects == 5
        with pytest.raises(UsageError, match="holds 1..15 objects, got 16"):
            SimBridgeConfig(objects=16)
        session.reconfigure(SimBridgeConfig(objects=5, seed=1))  # same world: the same env
        assert session.next_env is built
        session.reconfigure(SimBridgeConfig(objects=3))  # the running world: the built one goes
        assert session.next_env is None and session.env is running
        session.reconfigure(SimBridgeConfig(objects=5))
        built = session.next_env
        session.reset(clock)
        assert len(session.info["colors"]) == 5
        assert session.env is built and session.next_env is None
    finally:
        session.close()


def test_a_new_worlds_first_task_comes_from_the_seed():
    """The first task after a change of world is the seed's, in every run: a new env reset
    unseeded drew it from fresh OS entropy (a reconfiguration test solved it, or not, by chance:
    issue 40, a loaded full-suite run). Env and back, and objects and back."""
    from itertools import count

    from ha_sim_bridge.node_params import SimBridgeConfig
    from ha_sim_bridge.session import SimSession

    def tasks(*worlds: dict) -> list[tuple]:
        clock = count(1).__next__
        session = SimSession(SimBridgeConfig(seed=3))
        try:
            out = []
            for world in ({}, *worlds):
                session.reconfigure(SimBridgeConfig(seed=3, **world))
                session.reset(clock)
                out.append((session.config.env, np.round(session.info["positions"], 6).tolist(),
                            np.round(session.info["goal_positions"], 6).tolist()))
            return out
        finally:
            session.close()

    for away in ({"env": "tabletop-rearrange"}, {"objects": 5}):
        first, elsewhere, back = tasks(away, {})
        assert back == first  # the block-rearrange world anew: its first task again
        assert tasks(away) == [first, elsewhere]  # and the other world's first task, every run
