"""planner node, callback by callback: its inputs are handed to the node's callbacks directly (no
DDS in between), so each test can check exactly what was published, answered and logged.

These check the adapter: the parameters that load the graph (env and entities refusals, the
seeded random fallback and sampling), the service's JSON, auto mode's publications with the
`max_retries` budget, and the node's log lines (decode errors, refusals, each action). What the
session takes, refuses and drops is tested without ROS in tests/ha_planner/test_planner_session.py.
"""
from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ha_msgs_py.codecs import action_from_json, entities_to_msg, msg_to_action, stamp_ns
from ha_msgs_py.entities_info import EntitiesInfo, entities_info_to_msg
from ha_msgs_py.refusals import msg_to_refusals
from ha_planner.control import ControlConfig, HAPolicy
from ha_planner.graph_files import load_graph, save_graph
from ha_sim_bridge.oracle import current_entities, goal_entities

from node_doubles import Sent
from stack_helpers import oracle_graph, status_msg

pytestmark = pytest.mark.timeout(120)


def _graph_with(tmp_path, name: str, **meta):
    """A copy of the test graph with ``meta`` fields set."""
    graph = load_graph(oracle_graph())
    return save_graph(dataclasses.replace(graph, meta=dataclasses.replace(graph.meta, **meta)),
                      tmp_path / name)


def _feed(node, task, obs: int = 20, goal: int = 10) -> None:
    node.on_entities("goal", entities_to_msg(goal_entities(task), goal))
    node.on_entities("current", entities_to_msg(current_entities(task), obs))


def _select(node) -> Trigger.Response:
    return node.on_select(Trigger.Request(), Trigger.Response())


def _info(source="oracle", z=11, s=2, n=256, **kw) -> String:
    return entities_info_to_msg(EntitiesInfo(source, z, s, n, **kw))


# ---- loading the graph -----------------------------------------------------------------------
def test_the_node_is_named_planner_and_logs_what_it_loaded(make, log):
    graph = load_graph(oracle_graph())
    node = make(oracle_graph(), entities="oracle")
    assert node.get_name() == "planner"
    assert log.lines("info") == [f"graph {oracle_graph()}: {graph.num_nodes} nodes, "
                                 f"{graph.num_edges} edges"]


def test_a_graph_built_for_another_env_is_refused(make, log, tmp_path):
    path = _graph_with(tmp_path, "br", env="block-rearrange")
    node = make(path, entities="oracle", env="block-stack")
    assert node.session.policy is None
    assert any("built for block-rearrange, not block-stack" in m for m in log.lines("error"))
    result = node.set_parameters([Parameter("env", value="block-rearrange")])[0]
    assert result.successful is True and node.session.policy is not None


def test_a_graph_built_on_other_entities_is_refused(make, log, tmp_path):
    path = _graph_with(tmp_path, "oracle", entities="oracle")
    node = make(path, entities="dslate")
    assert node.session.policy is None
    assert any(f"graph {path} was built on oracle entities, but entities is 'dslate'" in m
               for m in log.lines("error"))
    assert node.set_parameters([Parameter("entities", value="oracle")])[0].successful is True
    assert node.session.policy is not None


def test_the_random_fallback_replays_recorded_edge_actions_from_the_seed(make):
    edge_action = load_graph(oracle_graph()).edge_action

    def draws(seed: int) -> np.ndarray:
        policy = make(oracle_graph(), entities="oracle", seed=seed).session.policy
        return np.stack([policy.random_action() for _ in range(30)])

    a, b, c = draws(3), draws(3), draws(4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    for row in a:  # each draw is one of the graph's recorded edge actions
        assert np.any(np.all(edge_action == row, axis=1))
    assert len({tuple(r) for r in a}) > 5  # drawn across the edges, not one action


def test_alg2_sampling_follows_the_seed_parameter(make, task):
    """The node's policy samples as HAPolicy(seed=the `seed` parameter) does."""
    node = make(oracle_graph(), entities="oracle", seed=11)
    reference = HAPolicy(load_graph(oracle_graph()),
                         ControlConfig.for_env("block-rearrange", "paper"), seed=11)
    current, goal = current_entities(task), goal_entities(task)
    got = [node.session.policy.act(current, goal)[1] for _ in range(12)]
    want = [reference.act(current, goal)[1] for _ in range(12)]
    assert [(d.k, d.i, d.j) for d in got] == [(d.k, d.i, d.j) for d in want]
    assert len({d.k for d in want}) > 1  # categorical sampling chose among several constraints


# ---- the select-action service ---------------------------------------------------------------
def test_select_answers_with_the_decision_of_alg2(make, task):
    node = make(oracle_graph(), entities="oracle", seed=5)
    _feed(node, task)
    reference = HAPolicy(load_graph(oracle_graph()),
                         ControlConfig.for_env("block-rearrange", "paper"), seed=5)
    want_action, d = reference.act(current_entities(task), goal_entities(task))
    answer = _select(node)
    assert answer.success is True
    action, body = action_from_json(answer.message)
    np.testing.assert_allclose(action, want_action, atol=1e-6)
    assert (body["source"], body["constraint"], body["edge"]) == (d.source, d.k, [d.i, d.j])
    assert (body["observation_stamp_ns"], body["goal_stamp_ns"]) == (20, 10)


def test_select_says_what_is_missing(make, task, tmp_path):
    missing = make(tmp_path / "nope", entities="oracle")
    answer = _select(missing)
    assert answer.success is False
    assert answer.message == "no transition graph loaded; set the `graph` parameter"
    node = make(oracle_graph(), entities="oracle")
    answer = _select(node)
    assert answer.success is False and answer.message == "waiting for current and goal slot states"


# ---- auto mode -------------------------------------------------------------------------------
def test_auto_mode_acts_on_an_observation_stamped_1(make, task):
    node = make(oracle_graph(), entities="oracle", mode="auto")
    _feed(node, task, obs=1, goal=0)
    node.on_status(status_msg(obs=1, goal=0))
    assert [stamp_ns(m) for m in node.action_publisher.msgs] == [1]


@pytest.mark.parametrize("retries", [0, 2])
def test_refusals_are_retried_exactly_max_retries_times(make, task, retries):
    node = make(oracle_graph(), entities="oracle", mode="auto", max_retries=retries)
    _feed(node, task)
    node.on_status(status_msg(obs=20, stamp=100))
    for stamp in range(101, 106):  # five refusals of the same observation
        node.on_status(status_msg(obs=20, stamp=stamp, action_status="rejected: occupied"))
    # the same status again
    node.on_status(status_msg(obs=20, stamp=105, action_status="rejected: occupied"))
    assert len(node.action_publisher.msgs) == 1 + retries
    node.on_entities("current", entities_to_msg(current_entities(task), 30))
    node.on_status(status_msg(obs=30, stamp=106, step=1))
    node.on_status(status_msg(obs=30, stamp=107, action_status="rejected: occupied", step=1))
    # a new observation: a fresh budget
    assert len(node.action_publisher.msgs) == 2 + retries + min(retries, 1)


def test_auto_mode_logs_why_it_cannot_act_and_each_action(make, log, task, tmp_path):
    broken = make(tmp_path / "nope", entities="oracle", mode="auto")
    broken.on_status(status_msg(obs=20))
    errors = [(m, kw) for lv, m, kw in log.calls if lv == "error" and m.startswith("no action")]
    assert errors == [("no action for observation 20: no transition graph loaded; set the `graph` "
                       "parameter", {"throttle_duration_sec": 5.0})]
    node = make(oracle_graph(), entities="oracle", mode="auto")
    _feed(node, task)
    node.on_status(status_msg(obs=20))
    (sent,) = node.action_publisher.msgs
    (line,) = log.lines("debug")
    assert line.startswith("action for observation 20: [")
    logged = json.loads(re.search(r"\[[^\]]*\]", line).group(0))
    np.testing.assert_allclose(logged, np.round(msg_to_action(sent), 3), atol=1e-9)  # mm precision
    assert any(abs(v - round(v, 2)) > 1e-9 for v in logged)  # three decimals, not fewer
    assert "'source': 'edge'" in line and "'constraint'" in line


class _Undrawable(Sent):
    """A marker publisher with a subscriber, whose every message fails to go out."""

    def get_subscription_count(self) -> int:
        return 1

    def publish(self, msg) -> None:
        raise ValueError("cannot draw")


def test_a_refusal_goes_to_diagnostics_once_and_a_marker_failure_only_to_the_log(make, log, task):
    node = make(oracle_graph(), entities="oracle", mode="auto")
    node.diagnostics_publisher, node.marker_publisher = Sent(), _Undrawable()
    broken = entities_to_msg(current_entities(task), 20)
    broken.data = broken.data[:-8]
    node.on_entities("current", broken)
    node.on_entities("current", broken)
    (refusal,) = node.diagnostics_publisher.msgs
    (reason,) = msg_to_refusals(refusal)
    assert reason.startswith("current slot states refused: ") and reason in log.lines("error")
    _feed(node, task)
    node.on_status(status_msg(obs=20))
    node.on_entities("current", entities_to_msg(current_entities(task), 30))
    node.on_status(status_msg(obs=30, step=1))
    assert len(node.action_publisher.msgs) == 2  # the drawing failed, the actions went out
    assert [m for m in log.lines("error") if m.startswith("no markers")] == [
        "no markers: ValueError: cannot draw"]
    assert len(node.diagnostics_publisher.msgs) == 1  # no refusal: a stack runner goes on


# ---- slot states that do not fit -------------------------------------------------------------
def test_slot_states_from_other_weights_are_refused(make, log, task, tmp_path):
    path = _graph_with(tmp_path, "sha", checkpoint_sha="aaaa1111")
    node = make(path, entities="oracle")
    node.on_info(_info(checkpoint="bbbb2222", checkpoint_path="w/model.pt"))
    _feed(node, task)
    assert _select(node).message == "waiting for current and goal slot states"
    assert ("goal slot states refused: slot states come from dSLATE weights bbbb2222, but the "
            "graph was built "
            "on aaaa1111 (w/model.pt)") in log.lines("error")
    node.on_info(_info(checkpoint="aaaa1111"))  # the right weights: the latched states fit now
    assert _select(node).success is True


def test_bad_messages_are_logged_with_what_was_dropped(make, log, task):
    node = make(oracle_graph(), entities="oracle")
    broken = entities_to_msg(current_entities(task), 20)
    broken.data = broken.data[:-8]
    node.on_entities("current", broken)
    node.on_entities("current", broken)
    refused = [m for m in log.lines("error") if m.startswith("current slot states refused: ")]
    assert len(refused) == 1  # logged once
    status = status_msg(obs=20)
    status.status[0].values = status.status[0].values[:2]
    node.on_status(status)
    assert any(m.startswith("episode status dropped: ") for m in log.lines("error"))
    node.on_info(String(data="[1, 2]"))
    node.on_info(String(data="[1, 2]"))
    dropped = [m for m in log.lines("error") if m.startswith("entities info dropped: ")]
    assert dropped == ["entities info dropped: entities info is not an EntitiesInfo JSON: not a "
                       "JSON object"]
    assert node.session.info is None


