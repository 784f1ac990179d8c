"""``ha graph build | show``: build the transition graph from an offline dataset (Alg. 1) and
inspect it (statistics; t-SNE with mean attention masks, paper Fig. 3a)."""
from __future__ import annotations

from ha_msgs_py.envs import ENV_NAMES
from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import action_parsers, add_flags, bounded_float, bounded_int, flag_values
from ha_msgs_py.files import make_dir, write_json
from ha_msgs_py.vocabulary import ENTITY_SOURCES
from ha_planner.graph_meta import GraphConfig

from .execution import add_executor_flags, executor_from


def register(subparsers) -> None:
    add = action_parsers(subparsers, "graph", "build or inspect the transition graph (Alg. 1)")
    b = add("build", "isolate, cluster, bind and create-edge over a dataset")
    b.add_argument("--env", required=True,
                   help=" | ".join(ENV_NAMES))
    b.add_argument("--data", required=True, help="offline dataset directory (ha data generate)")
    b.add_argument("--entities", choices=ENTITY_SOURCES, default=ENTITY_SOURCES[0])
    b.add_argument("--checkpoint", default=None,
                   help="dSLATE checkpoint (default: the env's shipped one)")
    b.add_argument("--out", required=True,
                   help="graph directory to write (graph.npz + graph.json): a new one, or one "
                        "holding only a graph, which is replaced as one unit")
    b.add_argument("--max-episodes", type=bounded_int(1, 10**9), default=None,
                   help="use only the first N dataset episodes")
    b.add_argument("--num-slots", type=bounded_int(1, 128), default=None,
                   help="slots K (default: objects + 1 / training K)")
    b.add_argument("--iterations", type=bounded_int(1, 100), default=None,
                   help="dSLATE slot iterations (default 7, Appx. B.2)")
    # Alg. 1's config: every GraphConfig field (unset: the env's Table 6/7 or the field's default)
    add_flags(b.add_argument_group("Alg. 1 (GraphConfig; unset: the env's or the default)"),
              GraphConfig)
    add_executor_flags(b, workers=1)  # dSLATE's encoding pass, the slow part, as units
    b.set_defaults(func=_build)
    s = add("show", "print statistics and draw the t-SNE / mean-mask figures")
    s.add_argument("graph", help="graph directory")
    s.add_argument("--out", required=True,
                   help="directory for graph_tsne.png, node_masks.png, stats.json")
    s.add_argument("--perplexity", type=bounded_float(0.0, 10_000.0, above=True), default=30.0,
                   help="t-SNE perplexity (> 0, below the node count)")
    s.add_argument("--seed", type=bounded_int(0, 2**32 - 1), default=0, help="t-SNE seed")
    s.set_defaults(func=_show)


def _build(args) -> int:
    import json

    from ha_planner.build import build_graph
    from ha_planner.graph_files import save_graph
    from ha_sim_bridge.dataset import OfflineDataset

    from ..eval.entity_sources import dataset_chunks, graph_source

    ds = OfflineDataset(args.data)
    if ds.meta["env"] != args.env:
        raise UsageError(f"{args.data} holds {ds.meta['env']} data, not {args.env}")
    config = GraphConfig.for_env(args.env, **flag_values(args, GraphConfig))
    executor = executor_from(args, args.workers)  # in this process for one worker
    try:
        chunks = dataset_chunks(ds, args.entities, args.num_slots, args.checkpoint,
                                max_episodes=args.max_episodes, iterations=args.iterations,
                                executor=executor)
        graph = build_graph(chunks, config, graph_source(ds, args.entities, args.checkpoint,
                                                         args.num_slots))
    finally:
        executor.close()
    save_graph(graph, args.out)
    print(json.dumps(graph.statistics(), indent=2))
    print(f"graph with {graph.num_nodes} nodes and {graph.num_edges} edges written to {args.out}")
    return 0


def _show(args) -> int:
    import json

    from ha_planner.graph_files import load_graph

    from ..eval.plots import plot_graph, plot_node_masks

    graph = load_graph(args.graph)
    out = make_dir(args.out)
    stats = graph.statistics()
    write_json(out / "stats.json", stats)
    print(json.dumps(stats, indent=2))
    for path in (plot_graph(graph, out / "graph_tsne.png", args.perplexity, args.seed),
                 plot_node_masks(graph, out / "node_masks.png")):
        print(f"wrote {path}")
    return 0
