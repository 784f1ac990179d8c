"""PlannerSession and check_compatible, without ROS: what the planner takes, refuses, drops and
acts on, with the exact reasons it reports, the retry budget and the stamps of the pair it plans on
(the node only decodes, publishes and logs these;
tests/ha_planner/test_node_planner_callbacks.py)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ha_msgs_py.codecs import EpisodeStatus
from ha_msgs_py.entities import Entities
from ha_msgs_py.entities_info import EntitiesInfo
from ha_msgs_py.errors import OperationError
from ha_planner.control import ControlConfig, HAPolicy
from ha_planner.graph_files import load_graph
from ha_planner.session import EpisodeOver, NotReady, PlannerSession, check_compatible
from ha_sim_bridge.oracle import current_entities, goal_entities

from stack_helpers import oracle_graph


def _policy(graph, seed: int = 0, **meta) -> HAPolicy:
    if meta:
        graph = dataclasses.replace(graph, meta=dataclasses.replace(graph.meta, **meta))
    return HAPolicy(graph, ControlConfig.for_env("block-rearrange", "paper"), seed=seed)


def _session(graph, source="oracle", seed: int = 0, **meta):
    refusals: list[str] = []
    policy = None if graph is None else _policy(graph, seed, **meta)
    return PlannerSession(source, policy, refuse=refusals.append), refusals


def _feed(session, task, obs: int = 20, goal: int = 10) -> None:
    session.on_entities("goal", goal, goal_entities(task))
    session.on_entities("current", obs, current_entities(task))


def _status(obs: int, goal: int = 10, action_status: str = "reset", step: int = 0,
            done: bool = False):
    return EpisodeStatus("block-rearrange", 0, step, 10, "task", obs, goal, action_status, done,
                         False, 5, (), 0.0)


def _info(source="oracle", z=11, s=2, n=256, **kw) -> EntitiesInfo:
    return EntitiesInfo(source, z, s, n, **kw)


def _acts(session, max_retries: int) -> int:
    """1 if auto mode acts now (and acts), else 0."""
    if not session.should_act(max_retries):
        return 0
    session.act()
    return 1


# ---- the gate --------------------------------------------------------------------------------
def test_check_compatible_names_each_mismatch(graph, task):
    cur = current_entities(task)
    assert check_compatible(graph, None, cur, "oracle") is None
    assert check_compatible(graph, _info(), cur, "oracle") is None
    assert check_compatible(graph, _info(), cur, "dslate") == \
        "slot states come from oracle, but this planner plans on dslate entities"
    assert check_compatible(graph, _info(z=12), cur, "oracle") == \
        "slot states have (Dz, Ds, N) = (11, 2, 256), but oracle announced (12, 2, 256)"
    # the info is checked without a graph
    assert check_compatible(None, _info(z=12), cur, "oracle") is not None
    wide = Entities(cur.z, cur.s, np.concatenate([cur.attn, cur.attn], axis=1))
    assert check_compatible(None, None, wide, "oracle") is None
    assert check_compatible(graph, None, wide, "oracle") == \
        "slot states have attn of width 512, but the graph's nodes have 256"
    other = dataclasses.replace(graph,
                                meta=dataclasses.replace(graph.meta, checkpoint_sha="aaaa1111"))
    assert check_compatible(other, _info(checkpoint="aaaa1111"), cur, "oracle") is None
    # no weights named: not checked
    assert check_compatible(other, _info(checkpoint=""), cur, "oracle") is None
    assert check_compatible(other, _info(checkpoint="bbbb2222", checkpoint_path="w/model.pt"), cur,
                            "oracle") == \
        ("slot states come from dSLATE weights bbbb2222, but the graph was built on aaaa1111 "
         "(w/model.pt)")


def test_slot_states_from_other_weights_are_refused_until_the_right_info(graph, task):
    session, refusals = _session(graph, checkpoint_sha="aaaa1111")
    session.on_info(_info(checkpoint="bbbb2222", checkpoint_path="w/model.pt"))
    _feed(session, task)
    with pytest.raises(NotReady, match="^waiting for current and goal slot states$"):
        session.select()
    assert ("goal slot states refused: slot states come from dSLATE weights bbbb2222, but the "
            "graph was built "
            "on aaaa1111 (w/model.pt)") in refusals
    session.on_info(_info(checkpoint="aaaa1111"))  # the right weights: the latched states fit now
    choice = session.select()
    assert (choice.observation_stamp_ns, choice.goal_stamp_ns) == (20, 10)


def test_the_graphs_recorded_entity_widths_are_checked(graph, task):
    session, refusals = _session(graph, entity_widths={"z": 12, "s": 2, "attn": 256})
    _feed(session, task)
    with pytest.raises(NotReady, match="^waiting for current and goal slot states$"):
        session.select()
    assert refusals == [
        "goal slot states refused: slot states have widths {'z': 11, 's': 2, 'attn': 256}, but "
        "the graph "
        "was built on {'z': 12, 's': 2, 'attn': 256}",
        "current slot states refused: slot states have widths {'z': 11, 's': 2, 'attn': 256}, but "
        "the graph "
        "was built on {'z': 12, 's': 2, 'attn': 256}"]


def test_each_reason_is_reported_once(graph, task):
    session, refusals = _session(graph, entity_widths={"z": 12, "s": 2, "attn": 256})
    for _ in range(3):
        _feed(session, task)
    assert len(refusals) == 2
    session.refuse("plain")
    session.refuse("plain")
    assert refusals[-1] == "plain" and len(refusals) == 3


# ---- the pair --------------------------------------------------------------------------------
def test_select_says_what_is_missing(graph, task):
    missing, _ = _session(None)
    with pytest.raises(OperationError,
                       match="^no transition graph loaded; set the `graph` parameter$"):
        missing.select()
    session, _ = _session(graph)
    with pytest.raises(NotReady, match="^waiting for current and goal slot states$"):
        session.select()
    cur = current_entities(task)
    more = Entities(np.zeros((9, cur.z.shape[1])), np.zeros((9, cur.s.shape[1])),
                    np.zeros((9, cur.attn.shape[1])))
    session.on_entities("goal", 10, more)
    session.on_entities("current", 20, cur)
    with pytest.raises(NotReady) as info:
        session.select()
    assert str(info.value) == (f"goal has 9 slots but the observation {cur.num_slots}: "
                               "perceive both with the same num_slots")


def test_a_stale_pair_is_not_planned_on(graph, task):
    session, _ = _session(graph)
    _feed(session, task)
    session.on_status(_status(obs=21), 100)
    with pytest.raises(NotReady) as info:
        session.select()
    assert str(info.value) == "stale slot states: observation 20 / goal 10, episode has 21 / 10"
    session.on_status(_status(obs=20, goal=11), 101)
    with pytest.raises(NotReady, match="observation 20 / goal 10, episode has 20 / 11$"):
        session.select()
    session.on_status(_status(obs=20), 102)
    assert session.select().observation_stamp_ns == 20


def test_select_is_alg2_on_the_pair(graph, task):
    session, _ = _session(graph, seed=5)
    _feed(session, task)
    want_action, d = _policy(graph, seed=5).act(current_entities(task), goal_entities(task))
    choice = session.select()
    np.testing.assert_allclose(choice.action, want_action, atol=1e-6)
    assert choice.decision == {"source": d.source, "constraint": d.k, "edge": [d.i, d.j]}
    assert (choice.observation_stamp_ns, choice.goal_stamp_ns) == (20, 10)


# ---- auto mode -------------------------------------------------------------------------------
def test_auto_mode_acts_on_an_observation_stamped_1(graph, task):
    session, _ = _session(graph)
    _feed(session, task, obs=1, goal=0)
    assert not session.should_act(3)  # no status yet
    session.on_status(_status(obs=1, goal=0), 2)
    assert session.should_act(3) and session.act().observation_stamp_ns == 1


def test_a_done_episode_is_not_acted_on(graph, task):
    session, _ = _session(graph)
    _feed(session, task)
    session.on_status(_status(obs=20, done=True), 100)
    assert not session.should_act(3)


def test_a_new_status_for_an_acted_observation_is_no_reason_to_act_again(graph, task):
    session, _ = _session(graph)
    _feed(session, task)
    session.on_status(_status(obs=20), 100)
    acted = _acts(session, 5)
    for stamp in (101, 102):  # newer statuses, not refusals
        session.on_status(_status(obs=20, action_status="moved"), stamp)
        acted += _acts(session, 5)
    assert acted == 1


@pytest.mark.parametrize("retries", [0, 2])
def test_refusals_are_retried_exactly_max_retries_times(graph, task, retries):
    session, _ = _session(graph)
    _feed(session, task)
    session.on_status(_status(obs=20), 100)
    acted = _acts(session, retries)
    for stamp in range(101, 106):  # five refusals of the same observation
        session.on_status(_status(obs=20, action_status="rejected: occupied"), stamp)
        acted += _acts(session, retries)
    # the same status again
    session.on_status(_status(obs=20, action_status="rejected: occupied"), 105)
    acted += _acts(session, retries)
    assert acted == 1 + retries
    session.on_entities("current", 30, current_entities(task))
    session.on_status(_status(obs=30, step=1), 106)
    acted += _acts(session, retries)
    session.on_status(_status(obs=30, action_status="rejected: occupied", step=1), 107)
    acted += _acts(session, retries)
    assert acted == 2 + retries + min(retries, 1)  # a new observation: a fresh budget


def test_a_pair_that_is_not_ready_is_tried_again_on_the_next_status(graph, task):
    session, _ = _session(graph)
    session.on_entities("goal", 10, goal_entities(task))
    session.on_status(_status(obs=20), 100)
    assert session.should_act(3)
    with pytest.raises(NotReady):
        session.act()
    session.on_entities("current", 20, current_entities(task))
    assert _acts(session, 3) == 1  # not counted as acted on: the first try had no pair


# ---- new info: both streams are checked again ------------------------------------------------
@pytest.mark.parametrize("fits", ["current", "goal"])
def test_new_info_drops_exactly_the_stream_that_no_longer_fits(graph, task, fits):
    """With no info and no recorded widths only the state width is checked, so a current and a goal
    with different z widths are both taken (and not acted on); info announcing one z width drops
    the other."""
    session, refusals = _session(graph, entity_widths=None)
    cur, goal = current_entities(task), goal_entities(task)
    wide = {k: Entities(np.concatenate([e.z, e.z[:, :1]], axis=1), e.s, e.attn)
            for k, e in (("current", cur), ("goal", goal))}
    plain = {"current": cur, "goal": goal}
    stamps = {"current": 20, "goal": 10}
    dropped = "goal" if fits == "current" else "current"
    assert session.on_entities(fits, stamps[fits], plain[fits])
    assert session.on_entities(dropped, stamps[dropped], wide[dropped])
    with pytest.raises(NotReady) as info:  # both taken, but they cannot be aligned: the pair waits
        session.select()
    message = str(info.value)
    assert message.startswith("goal and observation slot states differ in (goal, observation) "
                              "widths {'z': (")
    assert refusals.count(message) == 1
    with pytest.raises(NotReady):
        session.select()
    assert refusals.count(message) == 1  # reported once
    session.on_info(_info(z=cur.z.shape[1]))
    with pytest.raises(NotReady, match="^waiting for current and goal slot states$"):
        session.select()
    assert any(m.startswith(f"{dropped} slot states dropped: ") for m in refusals)
    assert not any(m.startswith(f"{fits} slot states dropped") for m in refusals)
    # the stream that fitted was kept: a fitting message on the dropped stream completes the pair
    assert session.on_entities(dropped, stamps[dropped] + 1, plain[dropped])
    choice = session.select()
    want = (21, 10) if dropped == "current" else (20, 11)
    assert (choice.observation_stamp_ns, choice.goal_stamp_ns) == want


def test_a_new_graph_or_source_takes_the_newest_states_that_fit_now(graph, task):
    session, refusals = _session(graph, entity_widths={"z": 12, "s": 2, "attn": 256})
    _feed(session, task)
    assert session.current is None and session.goal is None
    session.policy = _policy(graph)
    session.recheck()
    assert session.current[0] == 20 and session.goal[0] == 10
    session.on_info(_info())
    session.source = "dslate"
    session.recheck()
    assert session.current is None and session.goal is None
    assert refusals[-1] == ("goal slot states dropped: slot states come from oracle, but this "
                            "planner plans on "
                            "dslate entities")


def test_an_s_graph_checks_the_state_width(task):
    s_graph = load_graph(oracle_graph(40, "s"))  # nodes of the oracle's x-y states
    assert s_graph.centroids.shape[-1] == 2 != current_entities(task).attn.shape[-1]
    session, refusals = _session(s_graph)
    _feed(session, task)
    # s of width 2 fits, whatever the attention width
    assert session.select().observation_stamp_ns == 20
    cur = current_entities(task)
    wide = Entities(cur.z, np.concatenate([cur.s, cur.s[:, :1]], axis=1), cur.attn)
    assert not session.on_entities("current", 30, wide)
    assert refusals == ["current slot states refused: slot states have s of width 3, but the "
                        "graph's nodes have 2"]


def test_the_same_refusal_seen_twice_is_retried_once(graph, task):
    """Mid-budget, a re-delivered refusal (same status stamp) is no new refusal."""
    session, _ = _session(graph)
    _feed(session, task)
    session.on_status(_status(obs=20), 100)
    acted = _acts(session, 5)
    session.on_status(_status(obs=20, action_status="rejected: occupied"), 101)
    acted += _acts(session, 5)
    session.on_status(_status(obs=20, action_status="rejected: occupied"), 101)
    acted += _acts(session, 5)
    assert acted == 2


def test_without_a_graph_only_the_announced_source_and_widths_are_checked(task):
    session, _ = _session(None)
    cur = current_entities(task)
    assert session.mismatch(cur) is None
    session.on_info(_info(source="dslate"))
    assert session.mismatch(cur) == (
        "slot states come from dslate, but this planner plans on oracle entities")


# ---- no episode, an ended one, and actions that changed nothing (issues #27, #28) -------------
def _ep_status(obs: int, action_status: str = "reset", episode: int = 0, step: int = 0,
               terminated: bool = False, truncated: bool = False):
    return EpisodeStatus("block-rearrange", episode, step, 10, "task", obs, 10, action_status,
                         terminated, truncated, 5, (), 0.0)


def test_no_action_before_any_episode_or_after_it_ended(graph, task):
    session, _ = _session(graph)
    _feed(session, task)
    session.on_status(_ep_status(0, "no episode: waiting for ha/reset", episode=-1), 1)
    with pytest.raises(EpisodeOver, match=r"^no episode yet: the sim bridge waits for a reset "
                                          r"\(ha/reset\)$"):
        session.select()
    assert not session.should_act(3)
    session.on_status(_ep_status(20, "moved", step=3, terminated=True), 2)
    with pytest.raises(EpisodeOver, match=r"^episode 0 is over \(solved, step 3\); reset for a "
                                          r"new task$"):
        session.select()
    session.on_status(_ep_status(20, "moved", step=10, truncated=True), 3)
    with pytest.raises(EpisodeOver, match=r"^episode 0 is over \(at its horizon, step 10\)"):
        session.select()
    assert issubclass(EpisodeOver, NotReady)  # auto mode waits on it quietly
    session.on_status(_ep_status(20), 4)
    assert session.select().observation_stamp_ns == 20


class _Repeating:
    """Stands in for HAPolicy: Alg. 2's choices in turn (the last one repeated), and a fallback."""

    def __init__(self, graph, *choices, fallback=(0.3, 0.3, 0.04, 0, 0, 0)):
        self.graph, self.choices, self.calls = graph, [np.float32(c) for c in choices], 0
        self.random_action = lambda: np.array(fallback, np.float32)

    def act(self, current, goal):
        from ha_planner.control import Decision

        choice = self.choices[min(self.calls, len(self.choices) - 1)]
        self.calls += 1
        return np.array(choice), Decision("edge", np.arange(current.num_slots), 0, 1, 2)


A = (0.1, 0.1, 0.04, 0.1, 0.0, 0.0)
B = (-0.1, 0.1, 0.04, 0.0, -0.1, 0.0)


def _step(session, task, obs: int, action_status: str) -> object:
    session.on_entities("current", obs, current_entities(task))
    session.on_status(_ep_status(obs, action_status, step=obs // 10), obs + 1)
    assert session.should_act(2)
    return session.act(2, avoid_no_ops=True)


@pytest.mark.parametrize("status", ["occupied", "missed", "unchanged", "out_of_workspace"])
def test_an_action_that_changed_nothing_is_not_sent_again(graph, task, status):
    session, _ = _session(graph)
    session.policy = _Repeating(graph, A)
    session.on_entities("goal", 10, goal_entities(task))
    assert np.allclose(_step(session, task, 20, "reset").action, A)
    # the sim says A changed nothing: Alg. 2 chooses A twice more (max_retries = 2), then the
    # fallback's recorded edge action goes instead
    choice = _step(session, task, 30, status)
    assert session.policy.calls == 1 + 3
    assert np.allclose(choice.action, (0.3, 0.3, 0.04, 0, 0, 0))
    assert choice.decision["source"] == "no_op_fallback" and choice.observation_stamp_ns == 30
    # the budget counts no-ops in a row: the next no-op goes to the fallback at once, and neither
    # A nor the first fallback (no-ops of the same scene) is sent again
    session.policy.random_action = iter([(0.3, 0.3, 0.04, 0, 0, 0), B]).__next__
    assert np.allclose(_step(session, task, 40, status).action, B)
    assert session.policy.calls == 1 + 3 + 1
    # an action with an effect resets the count; A after it is sent as chosen
    assert np.allclose(_step(session, task, 50, "moved").action, A)


def test_a_re_choice_that_differs_is_taken_and_the_paper_semantics_stay_without_the_option(
        graph, task):
    session, _ = _session(graph)
    session.policy = _Repeating(graph, A, A, B)
    session.on_entities("goal", 10, goal_entities(task))
    _step(session, task, 20, "reset")
    choice = _step(session, task, 30, "occupied")
    assert np.allclose(choice.action, B) and choice.decision["source"] == "edge"
    plain, _ = _session(graph)
    plain.policy = _Repeating(graph, A)
    plain.on_entities("goal", 10, goal_entities(task))
    for obs, status in ((20, "reset"), (30, "occupied"), (40, "occupied")):
        plain.on_entities("current", obs, current_entities(task))
        plain.on_status(_ep_status(obs, status), obs + 1)
        assert plain.should_act(2) and np.allclose(plain.act(2).action, A)  # as published


def test_a_reconfiguration_is_proved_on_the_newest_slot_states(graph, task):
    graph = dataclasses.replace(graph, meta=dataclasses.replace(graph.meta, entities="oracle"))
    session, _ = _session(graph)
    assert session.misfit(graph, "dslate") is None  # nothing came yet
    _feed(session, task)
    assert session.misfit(graph, "oracle") is None
    assert session.misfit(graph, "dslate") == (
        "the newest current slot states would not fit: the graph was built on oracle entities, "
        "but entities is 'dslate'")
    session.on_info(_info())
    assert session.misfit(graph, "dslate") == ("the stack's slot states come from oracle, not "
                                               "dslate")
    other = dataclasses.replace(graph, meta=dataclasses.replace(graph.meta, entities="dslate"))
    assert check_compatible(other, None, current_entities(task), "oracle") == (
        "the graph was built on dslate entities, but entities is 'oracle'")
