"""Alg. 1's isolate pass across several chunks: isolate accuracy, entity widths, the s
representation's masks, min_change, and the buffer errors (each value computed here from the
synthetic grid's videos)."""
import numpy as np
import pytest

from ha_lab.eval.synthetic import GridWorld
from ha_msgs_py.entities import Entities
from ha_planner.build import TransitionChunk, build_graph, build_graph_from_arrays
from ha_planner.graph_meta import GraphConfig

W = GridWorld()


def test_isolate_accuracy_counts_every_chunk_and_only_labelled_transitions():
    ent, actions, moved = W.videos(30, 4, length=3, seed=3)
    wrong = moved.copy()
    wrong[20:] = (wrong[20:] + 1) % 4  # the last 10 videos name the wrong object
    wrong[:5, 0] = -1  # 5 transitions without a label are not counted
    g = build_graph_from_arrays(ent, actions, GraphConfig(num_clusters=16), moved=wrong,
                                slot_is_object=True, chunk_episodes=7)  # 5 chunks
    labelled = 30 * 2 - 5
    assert g.meta.isolate_accuracy == pytest.approx((labelled - 10 * 2) / labelled)
    assert g.meta.entity_widths == {"z": ent.z.shape[-1], "s": ent.s.shape[-1],
                                    "attn": ent.attn.shape[-1]}
    assert g.meta.transitions == 60 and g.meta.transitions_used == 60


def test_the_s_representation_keeps_each_nodes_mean_attention_mask():
    ent, actions, moved = W.videos(200, 3, length=3, seed=4)
    g = build_graph_from_arrays(ent, actions, GraphConfig(representation="s", num_clusters=16),
                                moved=moved, slot_is_object=True)
    # s is the cell centre over the grid's half-width: a node is one cell, its mean mask that
    # cell's mask
    half = W.grid * W.cell / 2
    for n in range(g.num_nodes):
        cell = int(np.argmin(np.linalg.norm(W.cells[:, :2] - g.centroids[n, :2] * half, axis=1)))
        assert np.allclose(g.node_mean_attn[n].astype(np.float32), W.masks[cell], atol=2e-3), n


def test_a_transition_must_change_more_than_min_change():
    ent, actions, _ = W.videos(10, 3, length=2, seed=6)
    z, s, attn = ent.z.copy(), ent.s.copy(), ent.attn.copy()
    for a in (z, s, attn):
        a[:4, 1] = a[:4, 0]  # 4 videos where nothing moved: the change is exactly 0
    g = build_graph_from_arrays(Entities(z, s, attn), actions,
                                GraphConfig(num_clusters=8, min_change=0.0))
    assert g.meta.transitions_unchanged == 4 and g.meta.transitions_used == 6


def test_buffer_errors_name_the_problem():
    ent, actions, _ = W.videos(2, 3, length=3, seed=0)
    with pytest.raises(ValueError, match="^the buffer holds no transitions$"):
        build_graph(lambda: iter(()), GraphConfig())
    with pytest.raises(ValueError,
                       match=r"^actions \(2, 1, 6\) do not match 2 videos of 3 frames$"):
        build_graph(lambda: iter([TransitionChunk(ent, actions[:, :1])]), GraphConfig())
