"""Alg. 2's "edge" Decision field by field, argmax selection, even sampling among zero-distance
candidates, and the episode status message's text fields."""
import numpy as np
import pytest

from ha_lab.eval.synthetic import GridWorld
from ha_msgs_py.codecs import EpisodeStatus, status_to_msg
from ha_planner.control import ControlConfig, HAPolicy

from stack_helpers import grid_node

W = GridWorld()


def test_an_edge_decision_names_the_aligned_slot_its_nodes_and_the_candidates(grid_graph):
    colors = np.eye(3)
    goal = W.entities(np.array([5, 1, 2]), colors, 4)  # object 0: cell 0 -> 5; the others are done
    current = W.entities(np.array([0, 1, 2]), colors, 4).permute(np.array([2, 0, 3, 1]))
    policy = HAPolicy(grid_graph, ControlConfig(use_preconditions=False), seed=0)
    action, d = policy.act(current, goal)
    assert d.source == "edge" and d.k == 0 and d.perm.tolist() == [1, 3, 0, 2]
    assert (d.i, d.j) == (grid_node(grid_graph, 0), grid_node(grid_graph, 5))
    assert d.candidates.tolist() == [True, False, False,
                                     False] and d.probs.tolist() == [1.0, 0.0, 0.0, 0.0]
    assert np.allclose(action, grid_graph.edge_action[grid_graph.edge_index[d.i, d.j]])


def test_argmax_takes_the_first_farthest_constraint_without_a_draw(grid_graph):
    colors = np.eye(3)
    current = W.entities(np.array([0, 1, 2]), colors, 4)
    # objects 0 and 1 are equally far in mask distance
    goal = W.entities(np.array([3, 9, 2]), colors, 4)
    chosen = set()
    for seed in range(10):  # the same choice whatever the seed
        _, d = HAPolicy(grid_graph, ControlConfig(sample="argmax"), seed=seed).act(current, goal)
        assert d.probs.tolist() == pytest.approx([0.5, 0.5, 0.0, 0.0])
        chosen.add(d.k)
    assert chosen == {0}


def test_candidates_at_zero_distance_are_drawn_evenly():
    from types import SimpleNamespace

    policy = HAPolicy.__new__(HAPolicy)
    policy.config, policy.rng = SimpleNamespace(sample="categorical"), np.random.default_rng(0)
    k, probs = policy._sample(np.zeros(4), np.array([True, False, True, True]), policy.rng)
    assert probs.tolist() == pytest.approx([1 / 3, 0.0, 1 / 3, 1 / 3]) and k in (0, 2, 3)
    k, probs = policy._sample(np.array([0.2, 0.0, 0.3, 0.0]), np.array([True, True, True, False]),
                             policy.rng)
    # weights below 1 are still weights
    assert probs.tolist() == pytest.approx([0.4, 0.0, 0.6, 0.0])


def test_the_status_message_says_the_env_and_the_episode_state_in_words():
    def status(terminated, truncated):
        return EpisodeStatus("block-stack", 3, 4, 8, "task", 11, 10, "moved", terminated,
                             truncated, 4, (0,), 0.5)

    for (term, trunc), word in (((True, False), "solved"), ((False, True), "truncated"),
                                ((False, False), "running")):
        msg = status_to_msg(status(term, trunc), 12)
        item = msg.status[0]
        assert item.hardware_id == "block-stack" and msg.header.frame_id == ""
        assert item.message == f"episode 3 {word}, step 4/8"
