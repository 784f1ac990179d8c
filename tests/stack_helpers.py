"""Test helpers: a small oracle transition graph of block-rearrange, built once per test process.

250 random-move episodes of 4 cubes (about 4 s) give 16 nodes (one per grid cell) and nearly all
240 cell-to-cell edges, enough for Alg. 2 to solve 5- to 8-cube tasks with oracle entities.
"""
import atexit
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path


@lru_cache(maxsize=None)
def oracle_graph(episodes: int = 250, image_size: int | None = None) -> Path:
    """The graph directory (shared by the test modules of one run; removed at exit); built on
    images of ``image_size`` (None: the env's own, 64)."""
    from ha_planner.build import build_graph_from_arrays
    from ha_planner.graph_files import save_graph
    from ha_planner.graph_meta import GraphConfig
    from ha_sim_bridge.dataset import generate
    from ha_sim_bridge.oracle import dataset_entities

    out = Path(tempfile.mkdtemp(prefix="ha-test-graph-"))
    atexit.register(shutil.rmtree, out, True)
    ds = generate("block-rearrange", out / "data", episodes=episodes, num_objects=4,
                  image_size=image_size, progress=False)
    arrays = ds.load(("segmentation", "actions", "moved", "positions", "heights", "colors",
                      "mesh_ids"))
    entities = dataset_entities(arrays, ds.meta["workspace_low"], ds.meta["workspace_high"],
                                state="xy")
    graph = build_graph_from_arrays(entities, arrays["actions"],
                                    GraphConfig(representation="attn", num_clusters=16),
                                    moved=arrays["moved"])
    return save_graph(graph, out / "graph")


@lru_cache(maxsize=None)
def synthetic_grid_graph():
    """Alg. 1 on 300 random-move videos of 4 objects in the synthetic 4x4 grid (built once per
    process)."""
    from ha_lab.eval.synthetic import GridWorld
    from ha_planner.build import build_graph_from_arrays
    from ha_planner.graph_meta import GraphConfig

    ent, actions, moved = GridWorld().videos(300, 4, seed=2)
    return build_graph_from_arrays(ent, actions, GraphConfig(), moved=moved, slot_is_object=True)
