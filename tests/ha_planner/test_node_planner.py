"""planner node in process: select-action service, auto mode, stamps, bad input, graph files."""
import json

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import action_from_json, entities_to_msg, msg_to_action, stamp_ns
from ha_msgs_py.entities import Entities
from ha_planner.node import PlannerNode
from ha_sim_bridge.oracle import current_entities, goal_entities

from stack_helpers import status_msg

pytestmark = pytest.mark.timeout(120)


class Feed:
    """Publishers for the planner's three inputs."""

    def __init__(self, ros):
        self.current = ros.probe.create_publisher(PointCloud2, topics.CURRENT_ENTITIES,
                                                  qos.LATCHED)
        self.goal = ros.probe.create_publisher(PointCloud2, topics.GOAL_ENTITIES, qos.LATCHED)
        self.status = ros.probe.create_publisher(DiagnosticArray, topics.EPISODE_STATUS,
                                                 qos.LATCHED)
        ros.wait_for(lambda: all(p.get_subscription_count()
                                 for p in (self.current, self.goal, self.status)),
                     what="planner subscriptions")

    def pair(self, task, obs: int = 20, goal: int = 10) -> None:
        """The task's goal and current slot states, stamped ``goal`` and ``obs``."""
        self.goal.publish(entities_to_msg(goal_entities(task), goal))
        self.current.publish(entities_to_msg(current_entities(task), obs))


def _planner(ros, graph, **params):
    overrides = [Parameter("graph", value=str(graph))] + [Parameter(k, value=v)
                                                          for k, v in params.items()]
    return ros.add(PlannerNode(context=ros.context, parameter_overrides=overrides))


def _select(ros):
    return ros.call(Trigger, topics.SELECT_ACTION_SERVICE)


def _select_until(ros, ok):
    return ros.call_until(Trigger, topics.SELECT_ACTION_SERVICE, ok)


def test_service_answers_for_the_fresh_pair_only(ros, oracle_dir, task):
    _planner(ros, oracle_dir)
    feed = Feed(ros)
    assert "waiting" in _select(ros).message
    feed.pair(task)
    answer = _select_until(ros, lambda a: a.success)
    action, body = action_from_json(answer.message)
    assert (body["observation_stamp_ns"], body["goal_stamp_ns"],
            body["source"]) == (20, 10, "edge")
    picked = np.linalg.norm(task["positions"][:, :2] - action[:2], axis=1)
    assert picked.min() < task["pick_threshold"]  # it picks a cube
    k = int(np.argmin(picked))
    place = action[:3] + action[3:]
    # to its goal
    assert np.linalg.norm(place[:2] - task["goal_positions"][k, :2]) < task["pick_threshold"]
    feed.status.publish(status_msg(obs=30))  # a newer observation exists: the pair is stale
    _select_until(ros, lambda a: "stale" in a.message)


def test_auto_mode_acts_once_per_observation_until_done(ros, oracle_dir, task):
    _planner(ros, oracle_dir, mode="auto")
    feed = Feed(ros)
    actions = ros.listen(PoseArray, topics.ACTION, qos.ACTION)
    feed.pair(task)
    feed.status.publish(status_msg(obs=20))
    ros.wait_for(lambda: actions.msgs, what="auto action")
    assert stamp_ns(actions.msgs[0]) == 20 and msg_to_action(actions.msgs[0]).shape == (6,)
    feed.status.publish(status_msg(obs=20, step=0))  # same observation again: no new action
    feed.current.publish(entities_to_msg(current_entities(task), 40))
    feed.status.publish(status_msg(obs=40, step=1, done=True))  # over: no action either
    feed.current.publish(entities_to_msg(current_entities(task), 50))
    feed.status.publish(status_msg(obs=50, step=2))
    ros.wait_for(lambda: len(actions.msgs) >= 2, what="second auto action")
    assert [stamp_ns(m) for m in actions.msgs] == [20, 50]


def test_a_viewer_that_joins_after_an_action_gets_its_markers(ros, oracle_dir, task):
    """Markers are latched and published for every action, watched or not (RViz opened later,
    ``ros2 topic echo --once /ha/planner/markers``)."""
    from visualization_msgs.msg import MarkerArray

    _planner(ros, oracle_dir, mode="auto")
    feed = Feed(ros)
    actions = ros.listen(PoseArray, topics.ACTION, qos.ACTION)
    feed.pair(task)
    feed.status.publish(status_msg(obs=20))
    ros.wait_for(lambda: actions.msgs, what="auto action")
    late = ros.listen(MarkerArray, topics.MARKERS, qos.LATCHED)
    ros.wait_for(lambda: late.msgs, what="the last markers, latched")
    arrow = [m for m in late.msgs[-1].markers if m.ns == "action"]
    assert arrow and arrow[0].header.stamp.nanosec == 20


def test_no_action_for_the_previous_tasks_goal(ros, oracle_dir, task):
    """A new task (goal stamp 11) with the old goal's slot states (stamp 10) still latched:
    wait."""
    _planner(ros, oracle_dir, mode="auto")
    feed = Feed(ros)
    actions = ros.listen(PoseArray, topics.ACTION, qos.ACTION)
    feed.pair(task)
    feed.status.publish(status_msg(obs=20, goal=11))
    answer = _select_until(ros, lambda a: "stale" in a.message)
    assert not answer.success and "goal 10" in answer.message
    feed.goal.publish(entities_to_msg(goal_entities(task), 11))  # the new task's goal arrives
    ros.wait_for(lambda: actions.msgs, what="an action once the goal is the episode's")
    assert [stamp_ns(m) for m in actions.msgs] == [20]
    _, body = action_from_json(_select_until(ros, lambda a: a.success).message)
    assert body["goal_stamp_ns"] == 11


def test_bad_slot_states_are_dropped_and_node_goes_on(ros, oracle_dir, task):
    _planner(ros, oracle_dir)
    feed = Feed(ros)
    feed.goal.publish(entities_to_msg(goal_entities(task), 10))
    broken = entities_to_msg(current_entities(task), 20)
    broken.data = broken.data[:-8]  # truncated buffer
    feed.current.publish(broken)
    _select_until(ros, lambda a: "waiting" in a.message)  # still no current slot states
    cur = current_entities(task)
    more = Entities(np.zeros((9, cur.z.shape[1])), np.zeros((9, cur.s.shape[1])),
                    np.zeros((9, cur.attn.shape[1])))
    feed.goal.publish(entities_to_msg(more, 11))  # a goal with more slots than the observation
    feed.current.publish(entities_to_msg(cur, 21))
    _select_until(ros, lambda a: "slots" in a.message)
    feed.goal.publish(entities_to_msg(goal_entities(task), 12))
    _select_until(ros, lambda a: a.success)


def test_missing_and_corrupt_graph_files(ros, oracle_dir, task, tmp_path):
    node = _planner(ros, tmp_path / "nope")
    answer = _select(ros)
    assert not answer.success and "no transition graph" in answer.message
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    for f in ("graph.json", "graph.npz"):
        (corrupt / f).write_bytes((oracle_dir / f).read_bytes())
    (corrupt / "graph.npz").write_bytes(b"garbage")
    result = node.set_parameters([Parameter("graph", value=str(corrupt))])[0]
    assert result.successful is False and "checksum" in result.reason
    bad_mode = node.set_parameters([Parameter("mode", value="sometimes")])[0]
    assert bad_mode.successful is False and "mode" in bad_mode.reason
    assert node.set_parameters([Parameter("graph", value=str(oracle_dir))])[0].successful is True
    feed = Feed(ros)
    feed.pair(task)
    assert json.loads(_select_until(ros, lambda a: a.success).message)["source"] == "edge"


def test_auto_mode_retries_a_refused_action_a_bounded_number_of_times(ros, oracle_dir, task):
    _planner(ros, oracle_dir, mode="auto", max_retries=1)
    feed = Feed(ros)
    actions = ros.listen(PoseArray, topics.ACTION, qos.ACTION)
    feed.pair(task)
    feed.status.publish(status_msg(obs=20))
    ros.wait_for(lambda: len(actions.msgs) == 1, what="first action")
    feed.status.publish(status_msg(obs=20, action_status="rejected: occupied?", stamp=100))
    ros.wait_for(lambda: len(actions.msgs) == 2, what="a retry after the refusal")
    # retries spent
    feed.status.publish(status_msg(obs=20, action_status="rejected: again", stamp=101))
    feed.current.publish(entities_to_msg(current_entities(task), 30))
    feed.status.publish(status_msg(obs=30, step=1, stamp=102))
    ros.wait_for(lambda: len(actions.msgs) >= 3, what="the action for the next observation")
    assert [stamp_ns(m) for m in actions.msgs] == [20, 20, 30]


def test_control_parameters_reach_the_policy_and_bad_values_are_refused(ros, oracle_dir, task):
    """`ros2 param set /planner preset|sample|edge_action|fallback ...` changes Alg. 2's
    choices."""
    node = _planner(ros, oracle_dir)
    config = node.session.policy.config
    assert (config.sample, config.edge_action,
            config.fallback) == ("categorical", "last", "random")
    assert node.set_parameters([Parameter("preset", value="extended")])[0].successful is True
    config = node.session.policy.config
    assert (config.edge_action, config.fallback,
            config.respect_support) == ("regressed", "make_room", True)
    for name, value in (("sample", "argmax"), ("edge_action", "mean"),
                        ("fallback", "shortest_path")):
        assert node.set_parameters([Parameter(name, value=value)])[0].successful is True
        assert getattr(node.session.policy.config, name) == value
    assert node.session.policy.config.respect_support  # the preset's other choices stay
    for name, value in (("preset", "fancy"), ("sample", "softmax"), ("edge_action", "x"),
                        ("fallback", "y")):
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert result.successful is False and name in result.reason, (name, result.reason)
    # a refused value changes nothing
    assert node.session.policy.config.fallback == "shortest_path"
    # empty: the preset's again
    assert node.set_parameters([Parameter("sample", value="")])[0].successful is True
    assert node.session.policy.config.sample == "categorical"
    feed = Feed(ros)
    feed.pair(task)
    assert _select_until(ros, lambda a: a.success).success  # and it still plans
