"""Alg. 2's options, each against values worked out here: align's goal mask, the config's exact
refusals and presets, the build settings a policy reads from its graph, the seed, min_present,
and the four edge actions (last, mean, factored, regressed)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ha_lab.eval.synthetic import GridWorld
from ha_msgs_py.entities import Entities
from ha_msgs_py.errors import UsageError
from ha_msgs_py.vocabulary import EDGE_ACTIONS, FALLBACKS, SAMPLES
from ha_planner.control import ControlConfig, HAPolicy, align
from ha_planner.graph_meta import GraphConfig

from stack_helpers import grid_node

W = GridWorld()


# ---- align -----------------------------------------------------------------------------------
def test_align_matches_only_the_masked_goal_slots_first():
    """Goal slot 0 alone takes its nearest current slot (0); over both goal slots the summed
    distance would be lower with slot 0 on current slot 1 instead."""
    z_goal = np.array([[0.0], [0.06]], np.float32)
    z_cur = np.array([[0.05], [-0.2]], np.float32)
    goal = Entities(z_goal, np.zeros((2, 2), np.float32), np.ones((2, 4), np.float32))
    current = Entities(z_cur, np.zeros((2, 2), np.float32), np.ones((2, 4), np.float32))
    assert align(current, goal).tolist() == [1, 0]  # 0.2 + 0.01 < 0.05 + 0.26
    assert align(current, goal, np.array([True, False])).tolist() == [0, 1]
    assert align(current, goal, np.array([False, False])).tolist() == [0, 1]  # leftovers in order


# ---- the config --------------------------------------------------------------------------------
@pytest.mark.parametrize("field,allowed", [("sample", SAMPLES), ("edge_action", EDGE_ACTIONS),
                                           ("fallback", FALLBACKS)])
def test_a_bad_choice_is_refused_naming_the_field(field, allowed):
    with pytest.raises(UsageError) as err:
        ControlConfig(**{field: "nope"})
    assert str(err.value) == f"{field} must be one of {allowed}, got 'nope'"


def test_presets_set_exactly_their_choices():
    paper = ControlConfig.for_env("block-stack", "paper")
    assert paper == ControlConfig(use_preconditions=True)
    assert ControlConfig.for_env("block-rearrange") == ControlConfig(use_preconditions=False)
    extended = ControlConfig.for_env("block-stack", "extended")
    assert extended == ControlConfig(use_preconditions=True, edge_action="regressed",
                                     respect_support=True,
                                     free_destination=True, require_settled=True,
                                     fallback="make_room", same_place=0.02)
    tabletop = ControlConfig.for_env("tabletop-rearrange", "extended")
    assert tabletop.use_preconditions is False and tabletop.place_inset == 0.01  # dSLATE's
    assert ControlConfig.for_env("tabletop-rearrange", "extended", "oracle").place_inset == 0.002
    assert ControlConfig.for_env("tabletop-rearrange").place_inset is None  # the paper's
    assert ControlConfig.for_env("tabletop-rearrange-continuous", "extended").place_inset is None
    for bad in (-0.001, float("nan"), float("inf")):
        with pytest.raises(UsageError, match="place_inset"):
            ControlConfig(place_inset=bad)
    assert ControlConfig.for_env("block-rearrange", "extended").same_place is None
    assert ControlConfig.for_env(
        "block-stack", "extended", fallback="random", sample=None).fallback == "random"


# ---- what a policy reads from its graph ------------------------------------------------------
def _with_config(graph, **build):
    config = dataclasses.replace(graph.meta.build, **build) if build else None
    return dataclasses.replace(graph, meta=dataclasses.replace(graph.meta, config=config))


def test_reach_and_background_come_from_the_graphs_build_config(grid_graph):
    tuned = HAPolicy(_with_config(grid_graph, context_radius_scale=3.5, context_min_radius=0.2,
                                  background_fraction=0.7))
    assert tuned._reach == (3.5, 0.2) and tuned._background == 0.7
    # a graph without its build config: the build defaults
    bare = HAPolicy(_with_config(grid_graph))
    defaults = GraphConfig()
    assert bare._reach == (defaults.context_radius_scale,
                           defaults.context_min_radius) == (2.0, 0.05)
    assert bare._background == defaults.background_fraction == 0.5
    # the background fraction decides which slots are objects: 60% of the image is one at 0.7
    n = grid_graph.centroids.shape[1]
    attn = np.zeros((2, n), np.float32)
    attn[0, : int(0.6 * n)] = 1.0
    attn[1, : int(0.8 * n)] = 1.0
    ent = Entities(np.zeros((2, 3), np.float32), np.zeros((2, 3), np.float32), attn)
    assert tuned._objects(ent).tolist() == [True, False]
    assert bare._objects(ent).tolist() == [False, False]


def test_the_seed_fixes_the_categorical_draws(grid_graph):
    colors = np.eye(3)
    current = W.entities(np.array([0, 1, 2]), colors, 4)
    goal = W.entities(np.array([13, 14, 15]), colors, 4)

    def draws(seed):
        policy = HAPolicy(grid_graph, ControlConfig(use_preconditions=False), seed=seed)
        return [policy.act(current, goal)[1].k for _ in range(20)]

    assert draws(4) == draws(4)
    assert draws(4) != draws(5)
    assert len(set(draws(4))) > 1


def test_min_present_sets_which_slots_count(grid_graph):
    ent = Entities(np.zeros((3, 3), np.float32), np.zeros((3, 3), np.float32),
                   np.array([[0.05] + [0.0] * 255, [0.3] + [0.0] * 255, [2.0] + [0.0] * 255],
                            np.float32))
    # Entities.present's 0.1 tokens
    assert HAPolicy(grid_graph)._objects(ent).tolist() == [False, True, True]
    assert (HAPolicy(grid_graph, ControlConfig(min_present=0.5))._objects(ent).tolist()
            == [False, False, True])
    assert (HAPolicy(grid_graph, ControlConfig(min_present=0.01))._objects(ent).tolist()
            == [True, True, True])


# ---- edge actions ------------------------------------------------------------------------------
def _with_maps(graph, seed=0):
    """The graph with random state -> point maps (the grid's own maps are flat: every state of a
    node is the same mask), so a regressed action visibly depends on the states; no boxes hold
    the points (as in graphs built before them)."""
    rng = np.random.default_rng(seed)
    shape = graph.node_pick_map.shape  # [M, 3, D + 1]
    return dataclasses.replace(graph, node_pick_map=rng.normal(0, 0.01, shape).astype(np.float32),
                               node_place_map=rng.normal(0, 0.01, shape).astype(np.float32),
                               node_pick_bounds=None, node_place_bounds=None)


def test_a_nodes_box_holds_its_regressed_points(grid_graph):
    """The built grid graph keeps each node's box of points; the grid's cells are exact, so the
    boxes are the mean points and a map that wanders (here a random one) is held on them."""
    assert grid_graph.node_place_bounds is not None
    used = grid_graph.node_dst_count > 0
    np.testing.assert_allclose(grid_graph.node_place_bounds[used, 0], grid_graph.node_place[used],
                               atol=1e-6)
    wild = dataclasses.replace(grid_graph,
                               node_place_map=_with_maps(grid_graph).node_place_map * 100)
    i, j = grid_node(grid_graph, 0), grid_node(grid_graph, 5)
    d = grid_graph.centroids.shape[1]
    a = HAPolicy(wild, ControlConfig(edge_action="regressed"))._edge_action(
        i, j, None, W.masks[5][:d])
    np.testing.assert_allclose(a[:3] + a[3:], grid_graph.node_place[j], atol=1e-6)
    unheld = dataclasses.replace(wild, node_place_bounds=None)
    b = HAPolicy(unheld, ControlConfig(edge_action="regressed"))._edge_action(
        i, j, None, W.masks[5][:d])
    assert np.abs(b[:3] + b[3:] - grid_graph.node_place[j]).max() > 0.05


def test_the_four_edge_actions(grid_graph):
    graph = _with_maps(grid_graph)
    i, j = grid_node(graph, 0), grid_node(graph, 5)
    e = graph.edge_index[i, j]
    assert e >= 0
    policy = {how: HAPolicy(graph, ControlConfig(edge_action=how)) for how in EDGE_ACTIONS}
    np.testing.assert_array_equal(policy["last"]._edge_action(i, j), graph.edge_action[e])
    np.testing.assert_array_equal(policy["mean"]._edge_action(i, j), graph.edge_action_mean[e])
    # the two differ on this edge
    assert not np.allclose(graph.edge_action[e], graph.edge_action_mean[e])
    pick, place = graph.node_pick[i].astype(np.float64), graph.node_place[j].astype(np.float64)
    factored = policy["factored"]._edge_action(i, j, W.masks[3], W.masks[7])  # states are ignored
    np.testing.assert_allclose(factored, np.r_[pick, place - pick], atol=1e-6)
    # regressed: node i's state -> pick map at the source state, node j's state -> place map at the
    # goal
    d = graph.centroids.shape[1]
    s_src, s_dst = W.masks[0][:d].astype(np.float64), W.masks[5][:d].astype(np.float64)
    pm, qm = graph.node_pick_map[i].astype(np.float64), graph.node_place_map[j].astype(np.float64)
    want_pick = pm[:, :-1] @ s_src + pm[:, -1]
    want_place = qm[:, :-1] @ s_dst + qm[:, -1]
    regressed = policy["regressed"]
    np.testing.assert_allclose(regressed._edge_action(i, j, s_src, s_dst),
                               np.r_[want_pick, want_place - want_pick], atol=1e-5)
    np.testing.assert_allclose(regressed._edge_action(i, j, s_src),
                               np.r_[want_pick, place - want_pick], atol=1e-5)
    np.testing.assert_allclose(regressed._edge_action(i, j, None, s_dst),
                               np.r_[pick, want_place - pick], atol=1e-5)
    # the map moves the point: the test can tell them apart
    assert not np.allclose(want_place, place, atol=1e-3)


def test_act_regresses_from_the_chosen_entitys_current_and_goal_state(grid_graph):
    graph = _with_maps(grid_graph, seed=1)
    colors = np.eye(3)
    current = W.entities(np.array([0, 1, 2]), colors, 4)
    goal = W.entities(np.array([5, 1, 2]), colors, 4)
    policy = HAPolicy(graph, ControlConfig(edge_action="regressed", use_preconditions=False),
                      seed=0)
    action, d = policy.act(current, goal)
    assert d.source == "edge" and d.k == 0
    s_t, s_g = current.state(graph.representation)[d.perm][0], goal.state(graph.representation)[0]
    np.testing.assert_allclose(action, policy._edge_action(d.i, d.j, s_t, s_g), atol=1e-6)
    assert not np.allclose(action, policy._edge_action(d.i, d.j), atol=1e-4)  # the states matter


def test_place_inset_moves_a_regressed_place_toward_the_workspace_middle(grid_graph):
    """Each axis of the place point moves ``place_inset`` toward the middle of the dataset's
    workspace; the pick stays, so the displacement is the place's."""
    bare = _with_maps(grid_graph)
    data = {"workspace_low": [-0.3, -0.2, 0.0], "workspace_high": [0.1, 0.4, 0.1]}
    graph = dataclasses.replace(bare, meta=dataclasses.replace(bare.meta, data_meta=data))
    middle = np.array([-0.1, 0.1])
    i, j = grid_node(graph, 0), grid_node(graph, 5)
    d = graph.centroids.shape[1]
    s_src, s_dst = W.masks[0][:d], W.masks[5][:d]
    plain = HAPolicy(graph, ControlConfig(edge_action="regressed"))._edge_action(i, j, s_src,
                                                                                 s_dst)
    inset = HAPolicy(graph, ControlConfig(edge_action="regressed", place_inset=0.01))
    # without a recorded workspace there is no middle to move toward
    unknown = HAPolicy(bare, ControlConfig(edge_action="regressed", place_inset=0.01))
    np.testing.assert_array_equal(unknown._edge_action(i, j, s_src, s_dst), plain)
    moved = inset._edge_action(i, j, s_src, s_dst)
    place, want = plain[:3] + plain[3:], (plain[:3] + plain[3:]).copy()
    want[:2] -= np.sign(place[:2] - middle) * 0.01
    np.testing.assert_allclose(moved[:3], plain[:3], atol=1e-7)
    np.testing.assert_allclose(moved[:3] + moved[3:], want, atol=1e-6)
    assert np.abs(moved - plain).max() > 0.009
    # the stored edge action is the paper's: no inset
    last = HAPolicy(graph, ControlConfig(place_inset=0.01))._edge_action(i, j)
    np.testing.assert_array_equal(last, graph.edge_action[graph.edge_index[i, j]])
