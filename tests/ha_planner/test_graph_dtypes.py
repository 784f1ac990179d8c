"""The graph's arrays keep the dtypes graph.json records, and per-node quantiles of one-sample
nodes."""
import numpy as np

from ha_lab.eval.synthetic import GridWorld
from ha_planner.build import build_graph_from_arrays, create_edge
from ha_planner.graph_meta import GraphConfig
from ha_planner.grouped import group_quantile


def test_edge_arrays_are_int32_indices_and_float32_actions():
    ent, actions, moved = GridWorld().videos(60, 3, seed=1)
    g = build_graph_from_arrays(ent, actions, GraphConfig(num_clusters=16), moved=moved,
                                slot_is_object=True)
    assert g.edge_src.dtype == np.int32 and g.edge_dst.dtype == np.int32
    assert g.edge_action.dtype == np.float32 and g.edge_action_mean.dtype == np.float32
    edges = create_edge(np.array([3, 3, 1]), np.array([2, 2, 0]),
                        np.arange(18, dtype=np.float64).reshape(3, 6), 4)
    assert edges["edge_src"].tolist() == [1, 3] and edges["edge_dst"].tolist() == [0, 2]
    assert edges["edge_src"].dtype == np.int32 and edges["edge_action"].dtype == np.float32
    assert edges["edge_count"].tolist() == [1, 2]
    # the last of the two 3 -> 2 actions
    assert edges["edge_action"][1].tolist() == list(range(6, 12))
    assert edges["edge_action_mean"][1].tolist() == [3.0, 4.0, 5.0, 6.0, 7.0, 8.0]


def test_a_one_sample_node_is_its_own_quantile_wherever_it_sorts():
    assert group_quantile(np.array([0, 1, 1]), np.array([7.0, 1.0,
                                                         3.0]), 2, 0.5).tolist() == [7.0, 3.0]
    assert group_quantile(np.array([0]), np.array([4.0]), 1, 0.9).tolist() == [4.0]
