"""Alg. 2: align, select-constraint (filter, rank, sample), bind, the fallbacks, and full
episodes."""
import numpy as np
import pytest

from ha_lab.eval.synthetic import GridWorld
from ha_msgs_py.entities import Entities
from ha_planner.build import build_graph_from_arrays
from ha_planner.control import ControlConfig, HAPolicy, align
from ha_planner.graph_meta import GraphConfig

W = GridWorld()


def _scene(cells, colors, k=None):
    return W.entities(np.asarray(cells), np.asarray(colors, np.float32), k or len(cells) + 1)


def _cell_of_point(p):
    return int(np.argmin(np.linalg.norm(W.cells[:, :2] - p[:2], axis=1)))


def test_align_recovers_a_permutation_by_identity():
    rng = np.random.default_rng(0)
    colors = rng.uniform(0, 1, (5, 3))
    goal = _scene([0, 1, 2, 3, 4], colors)
    perm = rng.permutation(6)
    current = _scene([5, 6, 7, 8, 9], colors).permute(perm)
    aligned = current.permute(align(current, goal))
    assert np.allclose(aligned.z, goal.z)
    # a partial goal: only goal slots in the mask take part; the rest get the left-over slots
    mask = np.array([True, False, True, False, False, True])
    p = align(current, goal, mask)
    assert sorted(p.tolist()) == list(range(6))
    assert np.allclose(current.z[p][mask], goal.z[mask])


def test_selects_an_unsatisfied_constraint_and_returns_its_edge_action(grid_graph):
    colors = np.eye(3)
    goal = _scene([5, 1, 2], colors)  # object 0 must go from cell 0 to cell 5; the others are done
    current = _scene([0, 1, 2], colors)
    policy = HAPolicy(grid_graph, ControlConfig(use_preconditions=False), seed=0)
    action, d = policy.act(current, goal)
    assert d.source == "edge" and d.k == 0 and d.candidates.tolist() == [True, False, False, False]
    assert _cell_of_point(action[:3]) == 0 and _cell_of_point(action[:3] + action[3:]) == 5
    assert d.probs[0] == pytest.approx(1.0)


def test_categorical_sampling_weights_by_state_distance(grid_graph):
    colors = np.eye(4)[:, :3] + 0.1
    current = _scene([0, 1, 2, 3], colors)
    goal = _scene([4, 5, 2, 3], colors)
    picks = {0: 0, 1: 0}
    policy = HAPolicy(grid_graph, ControlConfig(), seed=1)
    for _ in range(200):
        _, d = policy.act(current, goal)
        picks[d.k] += 1
    assert picks[0] > 50 and picks[1] > 50  # both unsatisfied constraints are drawn
    _, d = HAPolicy(grid_graph, ControlConfig(sample="argmax"), seed=1).act(current, goal)
    assert d.k in (0, 1) and d.probs[[2, 3]].sum() == 0


def test_categorical_probabilities_follow_the_state_distance_of_each_constraint():
    """Appx. B.3: p(k) is proportional to d(s_t^k, s_g^k); argmax takes the farthest constraint."""
    ent, actions, moved = W.videos(300, 4, seed=2)
    graph = build_graph_from_arrays(ent, actions, GraphConfig(representation="s", num_clusters=16),
                                    moved=moved, slot_is_object=True)
    colors = np.eye(3)
    cells, goal_cells = [0, 5, 10], [1, 15, 10]  # one step, a long diagonal, already there
    current, goal = _scene(cells, colors), _scene(goal_cells, colors)
    half = W.grid * W.cell / 2
    scale = np.array([half, half, 0.08])
    d = [float(np.sum(((W.cells[a] - W.cells[b]) / scale) ** 2))
         for a, b in zip(cells, goal_cells)]
    expected = np.array(d) / sum(d)
    assert expected[1] > 5 * expected[0]  # the distances differ, so uniform sampling cannot pass
    config = ControlConfig(rank_metric="sqeuclidean", use_preconditions=False)
    policy = HAPolicy(graph, config, seed=3)
    counts = np.zeros(4)
    for _ in range(400):
        _, dec = policy.act(current, goal)
        assert dec.source == "edge"
        counts[dec.k] += 1
    assert np.allclose(dec.probs[:3], expected, atol=1e-6) and dec.probs[3] == 0
    assert abs(counts[0] / 400 - expected[0]) < 0.06 and counts[2] == counts[3] == 0
    _, dec = HAPolicy(graph, ControlConfig(rank_metric="sqeuclidean", sample="argmax",
                                           use_preconditions=False)).act(current, goal)
    assert dec.k == 1


def test_random_fallback_when_no_edge_exists(grid_graph):
    arrays = grid_graph.arrays()
    keep = ~((arrays["edge_src"] == 0) | (arrays["edge_dst"] == 0))  # node 0 has no edges left
    for key in ("edge_src", "edge_dst", "edge_action", "edge_action_mean", "edge_count"):
        arrays[key] = arrays[key][keep]
    graph = type(grid_graph)(**arrays, meta=grid_graph.meta)
    cell0 = int(np.argmax(W.masks @ graph.centroids[0]))
    colors = np.eye(3)
    current = _scene([cell0, 1 if cell0 != 1 else 2], colors[:2])
    goal = _scene([7, 1 if cell0 != 1 else 2], colors[:2])
    calls = []
    policy = HAPolicy(graph, ControlConfig(), random_action=lambda: calls.append(1) or np.ones(6),
                      seed=0)
    action, d = policy.act(current, goal)
    assert d.source == "random" and calls == [1] and np.all(action == 1)
    with pytest.raises(RuntimeError, match="random_action"):
        HAPolicy(graph, ControlConfig(), seed=0).act(current, goal)


def test_satisfied_constraints_are_filtered_out(grid_graph):
    colors = np.eye(3)
    goal = current = _scene([0, 1, 2], colors)
    _, d = HAPolicy(grid_graph, ControlConfig(), random_action=lambda: np.zeros(6), seed=0).act(
        current, goal)
    assert d.source == "random" and not d.candidates.any()


def test_shortest_path_fallback_plans_through_an_intermediate_node(grid_graph):
    arrays = grid_graph.arrays()
    src, dst = arrays["edge_src"], arrays["edge_dst"]
    i, j = int(src[0]), int(dst[0])
    keep = ~((src == i) & (dst == j))  # drop the direct edge i -> j
    for key in ("edge_src", "edge_dst", "edge_action", "edge_action_mean", "edge_count"):
        arrays[key] = arrays[key][keep]
    graph = type(grid_graph)(**arrays, meta=grid_graph.meta)
    ci, cj = (int(np.argmax(W.masks @ graph.centroids[n])) for n in (i, j))
    current, goal = _scene([ci], [[1, 0, 0]]), _scene([cj], [[1, 0, 0]])
    _, d = HAPolicy(graph, ControlConfig(), random_action=lambda: np.zeros(6)).act(current, goal)
    assert d.source == "random"  # the paper's fallback
    action, d = HAPolicy(graph, ControlConfig(fallback="shortest_path")).act(current, goal)
    assert d.source == "path" and len(d.path) == 3 and d.path[0] == i and d.path[-1] == j
    hop = d.path[1]
    assert hop not in (i, j) and graph.has_edge(i, hop) and graph.has_edge(hop, j)
    assert not graph.has_edge(i, j)  # the path goes around the dropped edge
    assert np.allclose(action, graph.edge_action[graph.edge_index[d.path[0], d.path[1]]])


def _simulate(graph, n, config, seed, partial=False):
    """A closed loop on the synthetic grid: pick within 0.05 m, snap to the nearest free cell."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(16)
    cells, goal_cells = perm[:n].copy(), perm[n:2 * n]
    colors = rng.uniform(0, 1, (n, 3))
    constrained = np.ones(n, bool) if not partial else rng.random(n) < 0.5
    goal = _scene(goal_cells[constrained], colors[constrained], n + 1)
    policy = HAPolicy(graph, config, random_action=lambda: rng.uniform(-0.3, 0.3, 6), seed=seed)
    for _ in range(2 * n):
        if np.all(cells[constrained] == goal_cells[constrained]):
            break  # the env terminates
        current = _scene(cells, colors).permute(rng.permutation(n + 1))
        action, _ = policy.act(current, goal)
        d = np.linalg.norm(W.cells[cells, :2] - action[:2], axis=1)
        c = _cell_of_point(action[:3] + action[3:])
        if d.min() <= 0.05 and c not in cells:
            cells[int(np.argmin(d))] = c
    return float(np.mean(cells[constrained]
                         == goal_cells[constrained])) if constrained.any() else 1.0


@pytest.mark.parametrize("n", [4, 7])
def test_closed_loop_on_the_synthetic_grid(grid_graph, n):
    assert np.mean([_simulate(grid_graph, n, ControlConfig(), s) for s in range(10)]) == 1.0


def test_partial_goals_ignore_unconstrained_objects(grid_graph):
    assert np.mean([_simulate(grid_graph, 6, ControlConfig(), s, partial=True)
                    for s in range(10)]) == 1.0


def test_stack_preconditions_filter_unsupported_destinations(stack_world):
    w, g = stack_world
    colors = np.array([[1, 0, 0], [0, 0, 1]], np.float32)
    # A on the table of column 0; its goal is on top of column 2, which is empty: impossible
    current = w.entities(np.array([0, 1]), colors, 3)
    goal = w.entities(np.array([5, 1]), colors, 3)
    policy = HAPolicy(g, ControlConfig.for_env("block-stack"), random_action=lambda: np.zeros(6))
    assert policy.act(current, goal)[1].source == "random"
    # with B at the bottom of column 2 it becomes possible
    current = w.entities(np.array([0, 2]), colors, 3)
    goal = w.entities(np.array([5, 2]), colors, 3)
    _, d = policy.act(current, goal)
    assert d.source == "edge" and d.k == 0
    # the rearrange envs ignore preconditions (Appx. B.3)
    assert not ControlConfig.for_env("block-rearrange").use_preconditions


def test_make_room_moves_the_block_on_top(stack_world):
    w, g = stack_world
    colors = np.array([[1, 0, 0], [0, 0, 1]], np.float32)
    # B sits on A in column 0 (B is where it should be); A must go to column 1: B must move first
    current = w.entities(np.array([0, 3]), colors, 3)
    goal = w.entities(np.array([1, 3]), colors, 3)
    policy = HAPolicy(g, ControlConfig.for_env("block-stack", "extended"), seed=0)
    _, d = policy.act(current, goal)
    assert d.source == "room" and d.k == 1


def test_a_block_rearrange_oracle_episode_with_5_objects_succeeds():
    from ha_lab.eval.harness import run_episode
    from ha_lab.eval.methods import MethodSpec, build_method
    from ha_sim_bridge.envs import make_env

    method = build_method(MethodSpec("ha", "block-rearrange"))  # the shipped oracle graph
    env = make_env("block-rearrange", num_objects=5)
    try:
        for seed in (0, 1):
            out = run_episode(env, method.make_agent(env, seed), seed)
            assert out["solved"] and out["fractional_success"] == 1.0
            assert out["steps"] <= env.horizon
    finally:
        env.close()


def test_entities_must_have_matching_slots(grid_graph):
    a = _scene([0, 1], np.eye(2, 3))
    b = Entities(np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 256)))
    with pytest.raises(ValueError, match="same number of slots"):
        HAPolicy(grid_graph).act(a, b)


def test_make_room_builds_a_support_in_the_partial_setting(stack_world):
    w, g = stack_world
    colors = np.array([[1, 0, 0], [0, 0, 1]], np.float32)
    # A must end on top of column 0, where it stands now on the table; B is unconstrained
    current = w.entities(np.array([0, 1]), colors, 3)
    goal = w.entities(np.array([3]), colors[:1], 3)
    policy = HAPolicy(g, ControlConfig.for_env("block-stack", "extended"), seed=0)
    _, d = policy.act(current, goal)
    assert d.source == "room" and d.k == 0  # A leaves its own future support
    # A elsewhere on the table: B (unconstrained) is moved under A's goal
    current = w.entities(np.array([2, 1]), colors, 3)
    _, d = policy.act(current, goal)
    node_cell = {n: int(np.argmax(w.masks @ g.centroids[n])) for n in range(g.num_nodes)}
    assert d.source == "room" and node_cell[d.j] == 0 and int(d.perm[d.k]) == 1


def _only_edges(graph, keep):
    arrays = graph.arrays()
    for key in ("edge_src", "edge_dst", "edge_action", "edge_action_mean", "edge_count"):
        arrays[key] = arrays[key][keep]
    return type(graph)(**arrays, meta=graph.meta)


def test_shortest_path_decision_names_slot_nodes_candidates_and_probabilities(grid_graph):
    """Every field of a "path" Decision, with the object in slot 1 so that perm is not the
    identity."""
    src, dst = grid_graph.arrays()["edge_src"], grid_graph.arrays()["edge_dst"]
    i, j = int(src[0]), int(dst[0])
    graph = _only_edges(grid_graph, ~((src == i) & (dst == j)))
    ci, cj = (int(np.argmax(W.masks @ graph.centroids[n])) for n in (i, j))
    # the object in slot 1, background in 0
    current = _scene([ci], [[1, 0, 0]]).permute(np.array([1, 0]))
    goal = _scene([cj], [[1, 0, 0]])
    action, d = HAPolicy(graph, ControlConfig(fallback="shortest_path")).act(current, goal)
    assert (d.source == "path" and d.k == 0 and (d.i, d.j) == (i, j) and d.path[0] == i
            and d.path[-1] == j)
    assert d.perm.tolist() == [1, 0]  # goal slot 0 (the object) is current slot 1
    # the background has no path
    assert d.candidates.tolist() == [True, False] and d.probs.tolist() == [1.0, 0.0]
    assert action.dtype == np.float32
    assert np.allclose(action, graph.edge_action[graph.edge_index[d.path[0], d.path[1]]])


def test_shortest_path_through_node_0_is_a_hop(grid_graph):
    """A first hop of node 0 is a hop (not "no path"): i's only out-edge goes to node 0."""
    src, dst = grid_graph.arrays()["edge_src"], grid_graph.arrays()["edge_dst"]
    i = next(int(a) for a, b in zip(src, dst) if a != 0 and b == 0)
    j = next(int(b) for a, b in zip(src, dst) if a == 0 and b not in (0, i))
    graph = _only_edges(grid_graph, (src != i) | (dst == 0))  # i -> 0 is the only way out of i
    ci, cj = (int(np.argmax(W.masks @ graph.centroids[n])) for n in (i, j))
    current, goal = _scene([ci], [[1, 0, 0]]), _scene([cj], [[1, 0, 0]])
    action, d = HAPolicy(graph, ControlConfig(fallback="shortest_path")).act(current, goal)
    assert d.source == "path" and d.path[:2] == (i, 0) and d.path[-1] == j
    assert np.allclose(action, graph.edge_action[graph.edge_index[i, 0]])


def test_random_fallback_decision_and_float32_action(grid_graph):
    src, dst = grid_graph.arrays()["edge_src"], grid_graph.arrays()["edge_dst"]
    graph = _only_edges(grid_graph, (src != 0) & (dst != 0))  # node 0 has no edges left
    cell0 = int(np.argmax(W.masks @ graph.centroids[0]))
    other = 1 if cell0 != 1 else 2
    current = _scene([cell0, other], np.eye(3)[:2]).permute(np.array([2, 0, 1]))
    goal = _scene([7, other], np.eye(3)[:2])
    policy = HAPolicy(graph, ControlConfig(), random_action=lambda: [0, 0, 0, 0, 0, 1], seed=0)
    action, d = policy.act(current, goal)
    assert (d.source == "random" and action.dtype == np.float32
            and action.tolist() == [0, 0, 0, 0, 0, 1])
    assert d.perm.tolist() == [1, 2, 0] and d.candidates.tolist() == [False, False, False]
    with pytest.raises(RuntimeError,
                       match="^no possible transition and no random_action to fall back on$"):
        HAPolicy(graph, ControlConfig(), seed=0).act(current, goal)


def test_make_room_decision_names_the_blocker_its_node_and_destination(stack_world):
    w, g = stack_world
    colors = np.array([[1, 0, 0], [0, 0, 1]], np.float32)
    current = w.entities(np.array([0, 3]), colors, 3)  # B on A in column 0; A must go to column 1
    goal = w.entities(np.array([1, 3]), colors, 3)
    for edge_action in ("last", "factored"):
        policy = HAPolicy(g, ControlConfig.for_env("block-stack", "extended",
                                                   edge_action=edge_action), seed=0)
        action, d = policy.act(current, goal)
        node_cell = {n: int(np.argmax(w.masks @ g.centroids[n])) for n in range(g.num_nodes)}
        # B, bound to its place on A
        assert d.source == "room" and d.k == 1 and node_cell[d.i] == 3
        assert node_cell[d.j] not in (0, 1, 3) and d.candidates.tolist() == [False, False, False]
        # the action picks B where it stands and puts it on the destination's place
        assert np.linalg.norm(action[:3] - w.cells[3]) < 0.02
        assert np.linalg.norm(action[:3] + action[3:] - w.cells[node_cell[d.j]]) < 0.02
