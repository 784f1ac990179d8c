"""Test helpers: small transition graphs, each built once per test process.

``oracle_graph``: 250 random-move episodes of 4 cubes of block-rearrange (about 4 s) give 16
nodes (one per grid cell) and nearly all 240 cell-to-cell edges, enough for Alg. 2 to solve 5- to
8-cube tasks with oracle entities. ``synthetic_grid_graph`` and ``stack_videos``: the synthetic
grid world's videos (``ha_lab.eval.synthetic``), random moves and two blocks stacking.
"""
import atexit
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path


@lru_cache(maxsize=None)
def oracle_graph(episodes: int = 250, representation: str = "attn",
                 image_size: int | None = None) -> Path:
    """The graph directory (shared by the test modules of one run; removed at exit); nodes of
    ``representation`` (``"s"``: the oracle's x-y states), built on images of ``image_size``
    (None: the env's own, 64)."""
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
                                    GraphConfig(representation=representation, num_clusters=16),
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


def grid_node(graph, cell: int) -> int:
    """The node of a graph built in the default synthetic grid whose centroid covers ``cell``."""
    import numpy as np

    from ha_lab.eval.synthetic import GridWorld

    return int(np.argmax(graph.centroids @ GridWorld().masks[cell]))


def stack_videos(episodes=40, length=4, seed=0):
    """(world, entities [E, T, 3, ...], actions [E, T-1, 6]): three columns x two levels of a 3x3
    synthetic grid (cell = 3 * level + column), two blocks.

    Each step moves a top block onto another column, where it lands on top (as in block-stack).
    """
    import numpy as np

    from ha_lab.eval.synthetic import GridWorld

    w = GridWorld(grid=3, tokens=6)
    rng = np.random.default_rng(seed)
    cells = np.zeros((episodes, length, 2), np.int64)
    actions = np.zeros((episodes, length - 1, 6), np.float32)
    for e in range(episodes):
        cols = list(rng.choice(3, size=2, replace=False))
        stacks = [[], [], []]
        for b, q in enumerate(cols):
            stacks[q].append(b)
        for t in range(length):
            for q, st in enumerate(stacks):
                for level, b in enumerate(st):
                    cells[e, t, b] = 3 * level + q
            if t == length - 1:
                break
            src = int(rng.choice([q for q in range(3) if stacks[q]]))
            dst = int(rng.choice([q for q in range(3) if q != src]))
            a = w.cells[cells[e, t, stacks[src][-1]]]
            stacks[dst].append(stacks[src].pop())
            b = w.cells[3 * (len(stacks[dst]) - 1) + dst]
            actions[e, t] = np.r_[a, b - a]
    colors = np.broadcast_to(np.array([[1, 0, 0], [0, 0, 1]], np.float32),
                             (episodes, length, 2, 3))
    return w, w.entities(cells, colors, num_slots=3), actions


def status_msg(obs: int, goal: int = 10, step: int = 0, done: bool = False,
               action_status: str = "reset", stamp: int | None = None):
    """The planner's input: the status message (stamped ``stamp``, default obs + 1) of episode 0
    of a 5-cube block-rearrange task at ``step``, its slot states stamped (obs, goal)."""
    from ha_msgs_py.codecs import EpisodeStatus, status_to_msg

    s = EpisodeStatus("block-rearrange", 0, step, 10, "task", obs, goal, action_status, done,
                      False, 5, (), 0.0)
    return status_to_msg(s, obs + 1 if stamp is None else stamp)
