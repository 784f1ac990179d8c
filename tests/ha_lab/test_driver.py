"""The stack runner's driver against a stand-in sim bridge (its reset service and episode
status), in process."""
from __future__ import annotations

import json

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from std_srvs.srv import Trigger

from ha_lab.cli.driver import EpisodeDriver
from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import EpisodeStatus, status_to_msg
from ha_msgs_py.errors import OperationError

pytestmark = pytest.mark.timeout(60)


def _status(episode: int, step: int = 0, goal_source: str = "task", done: bool = False):
    return EpisodeStatus(env="block-rearrange", episode=episode, step=step, horizon=8,
                         goal_source=goal_source, observation_stamp_ns=100 + step,
                         goal_stamp_ns=10 * episode, action_status="moved", terminated=done,
                         truncated=False, num_constraints=4, satisfied=(0, 1),
                         fractional_success=None if goal_source == "external" else 0.5,
                         objects=4, image_size=64)


class _Sim:
    """Answers a reset with episode 5 and publishes its status (or ``first``); ``then`` the
    statuses that follow, one per spin of a 0.05 s timer."""

    def __init__(self, ros, then: list[EpisodeStatus], first: EpisodeStatus | None = None) -> None:
        node, self.then, self.first = ros.probe, list(then), first or _status(5)
        self.pub = node.create_publisher(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
        node.create_service(Trigger, topics.RESET_SERVICE, self._reset)
        self._timer = None
        self._node = node

    def _reset(self, request, response):
        self.pub.publish(status_to_msg(self.first, 1))
        self._timer = self._node.create_timer(0.05, self._next)
        response.success, response.message = True, json.dumps({"episode": 5})
        return response

    def _next(self) -> None:
        if self.then:
            self.pub.publish(status_to_msg(self.then.pop(0), 2))


def test_an_episode_an_external_goal_replaced_is_over_with_its_last_status(ros):
    """Seen by hand: two `ros2 topic pub` goals while run_stack ran; the sim bridge adopted them
    (episodes 6 and 7) and run_stack waited the episode timeout for episode 5 to end."""
    _Sim(ros, [_status(5, step=2), _status(6, goal_source="external"),
               _status(7, step=3, goal_source="external")])
    driver = ros.add(EpisodeDriver(context=ros.context))
    status = driver.run_episode(ros.executor, timeout=30)
    assert (status.episode, status.step, status.fractional_success) == (5, 2, 0.5)
    assert driver.superseded_by in (6, 7)


def test_an_episode_replaced_before_its_first_status_is_not_scored(ros):
    """Found by hand (issue 40's sweep): a 100 Hz goal stream while run_stack ran replaced an
    episode before any status of it came, and run_stack ended the whole stack with an error."""
    _Sim(ros, [_status(7, goal_source="external")], first=_status(6, goal_source="external"))
    driver = ros.add(EpisodeDriver(context=ros.context))
    assert driver.run_episode(ros.executor, timeout=30) is None
    assert driver.superseded_by in (6, 7)


def test_the_closing_line_counts_the_scored_episodes_only():
    from ha_lab.cli.stack import mean_line

    done = [_status(5, step=2, done=True), _status(8, step=1)]
    assert mean_line(done, 2) == "mean fractional success over 2 episodes: 0.50"
    assert mean_line(done, 3) == ("mean fractional success over 2 episodes: 0.50 (1 superseded "
                                  "before their first status, not scored)")
    assert mean_line([], 4) == ("no episode of 4 was scored: each was superseded before its "
                                "first status came")


def test_an_episode_that_ends_is_not_superseded(ros):
    _Sim(ros, [_status(5, step=1), _status(5, step=2, done=True)])
    driver = ros.add(EpisodeDriver(context=ros.context))
    status = driver.run_episode(ros.executor, timeout=30)
    assert (status.episode, status.step, status.terminated, driver.superseded_by) == (
        5, 2, True, None)


def test_an_episode_still_running_times_out_naming_it(ros):
    _Sim(ros, [_status(5, step=1)])
    driver = ros.add(EpisodeDriver(context=ros.context))
    with pytest.raises(OperationError, match="waiting for episode 5 to end"):
        driver.run_episode(ros.executor, timeout=1)


def test_a_refusal_after_an_episode_ended_is_logged_and_the_next_episode_runs(ros):
    """Found by hand (issue 40's sweep): `ros2 param set /sim_bridge env block-stack`, then back,
    while run_stack ran: perception followed the sim bridge back before the planner did, whose
    graph refused one pair of the new weights' slot states, and run_stack stopped the stack."""
    from ha_msgs_py.refusals import refusal_to_msg

    sim = _Sim(ros, [_status(5, step=2, done=True)])
    driver = ros.add(EpisodeDriver(context=ros.context))
    assert driver.run_episode(ros.executor, timeout=30).done
    refusals = ros.probe.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DEFAULT)
    ros.wait_for(lambda: driver.count_publishers(topics.DIAGNOSTICS) >= 1, what="a publisher")
    refusals.publish(refusal_to_msg("current slot states refused: in transit", 3))
    ros.wait_for(lambda: driver.refusals, what="the refusal")
    sim.then.append(_status(5, step=3, done=True))  # the next reset answers episode 5 again
    status = driver.run_episode(ros.executor, timeout=30)
    assert (status.episode, status.step) == (5, 3)
    assert driver.refusals == ["current slot states refused: in transit"]
    with pytest.raises(OperationError, match="the planner's newest refusal: current slot states "
                                             "refused: in transit"):
        driver.spin_until(ros.executor, lambda: False, 0.5, "nothing")


def test_a_refusal_before_any_episode_ended_stops_the_wait(ros):
    from ha_msgs_py.refusals import refusal_to_msg

    driver = ros.add(EpisodeDriver(context=ros.context))
    refusals = ros.probe.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DEFAULT)
    ros.wait_for(lambda: driver.count_publishers(topics.DIAGNOSTICS) >= 1, what="a publisher")
    refusals.publish(refusal_to_msg("goal slot states refused: widths", 3))
    with pytest.raises(OperationError, match="^planner: goal slot states refused: widths$"):
        driver.spin_until(ros.executor, lambda: False, 30, "nothing")
