"""HAPolicy.explain: the stages of one Alg. 2 step from the body that acts, and explaining
changes nothing (the next act chooses as if it had not run)."""
import numpy as np
import pytest

from ha_lab.eval.synthetic import GridWorld
from ha_planner.control import ControlConfig, HAPolicy

W = GridWorld()


def _scene(cells, colors, k=None):
    return W.entities(np.asarray(cells), np.asarray(colors, np.float32), k or len(cells) + 1)


def test_explain_is_the_step_act_takes_next_and_draws_nothing(grid_graph):
    colors = np.eye(4)[:, :3] + 0.1
    current, goal = _scene([0, 1, 2, 3], colors), _scene([4, 5, 2, 3], colors)
    acting, explaining = (HAPolicy(grid_graph, ControlConfig(), seed=3) for _ in range(2))
    for _ in range(30):  # the categorical draw picks either constraint over these steps
        ex = explaining.explain(current, goal)
        want, d = acting.act(current, goal)
        action, e = explaining.act(current, goal)
        assert (ex.decision.k, e.k) == (d.k, d.k) and np.array_equal(action, want)
        np.testing.assert_array_equal(ex.action, want)
        assert ex.decision.perm.tolist() == d.perm.tolist() == ex.perm.tolist()


def test_the_stages_name_each_filter_and_every_possible_constraints_action(grid_graph):
    colors = np.eye(4)[:, :3] + 0.1
    current, goal = _scene([0, 1, 2, 3], colors), _scene([4, 5, 2, 3], colors)
    policy = HAPolicy(grid_graph, ControlConfig(use_preconditions=True, free_destination=True,
                                                respect_support=True, require_settled=True))
    ex = policy.explain(current, goal)
    assert list(ex.filters) == ["valid", "edge", "precondition", "support", "settled", "free"]
    assert np.array_equal(ex.possible, np.logical_and.reduce(list(ex.filters.values())))
    # objects 0 and 1 are to move; 2 and 3 are done, the last slot is the background
    assert ex.filters["valid"].tolist() == [True, True, False, False, False]
    assert ex.goal_on.tolist() == [True, True, True, True, False]
    assert sorted(ex.edge_actions) == np.flatnonzero(ex.possible).tolist() == [0, 1]
    s_t, s_g = ex.states
    for k, action in ex.edge_actions.items():
        np.testing.assert_array_equal(action, policy._edge_action(ex.scene.i[k], ex.scene.j[k],
                                                                  s_t[k], s_g[k]))
    np.testing.assert_array_equal(ex.action, ex.edge_actions[ex.decision.k])
    assert ex.room_actions == {}
    assert list(HAPolicy(grid_graph, ControlConfig(use_preconditions=False)).explain(
        current, goal).filters) == ["valid", "edge"]


def test_make_room_lists_every_move_it_could_take(stack_world):
    w, g = stack_world
    colors = np.array([[1, 0, 0], [0, 0, 1]], np.float32)
    # A and B must trade places: either makes room, on either of two free places
    current = w.entities(np.array([1, 0]), colors, 3)
    goal = w.entities(np.array([0, 1]), colors, 3)
    chosen = set()
    for seed in range(12):
        policy = HAPolicy(g, ControlConfig.for_env("block-stack", "extended"), seed=seed)
        ex = policy.explain(current, goal)
        action, d = policy.act(current, goal)
        assert not ex.possible.any() and ex.edge_actions == {} and ex.decision.j == d.j
        assert d.source == "room" and (d.k, d.j) in ex.room_actions
        np.testing.assert_array_equal(ex.room_actions[d.k, d.j], action)
        chosen.add((d.k, d.j))
    assert len(ex.room_actions) == 4 and {b for b, _ in ex.room_actions} == {0, 1}
    assert len(chosen) > 1 and chosen <= set(ex.room_actions)


def test_the_random_fallback_is_named_not_drawn(grid_graph):
    keep = (grid_graph.edge_src != 0) & (grid_graph.edge_dst != 0)  # node 0 has no edges left
    arrays = grid_graph.arrays()
    for key in ("edge_src", "edge_dst", "edge_action", "edge_action_mean", "edge_count"):
        arrays[key] = arrays[key][keep]
    graph = type(grid_graph)(**arrays, meta=grid_graph.meta)
    cell0 = int(np.argmax(W.masks @ graph.centroids[0]))
    current, goal = _scene([cell0], np.eye(3)[:1]), _scene([7], np.eye(3)[:1])
    drawn = []
    policy = HAPolicy(graph, ControlConfig(), random_action=lambda: drawn.append(1) or np.ones(6))
    ex = policy.explain(current, goal)
    assert ex.decision.source == "random" and ex.action is None and drawn == []
    assert ex.room_actions == {} and not ex.possible.any()
    assert policy.act(current, goal)[1].source == "random" and drawn == [1]
    with pytest.raises(RuntimeError, match="no random_action"):
        HAPolicy(graph, ControlConfig()).act(current, goal)
    assert HAPolicy(graph, ControlConfig()).explain(current, goal).action is None
