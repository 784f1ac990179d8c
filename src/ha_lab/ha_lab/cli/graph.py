"""``ha graph build | show``: build the transition graph from an offline dataset (Alg. 1) and
inspect it (statistics; t-SNE with mean attention masks, paper Fig. 3a)."""
from __future__ import annotations

import argparse

from ha_msgs_py.envs import ENV_NAMES
from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import finite_float
from ha_msgs_py.files import write_json


def register(subparsers) -> None:
    p = subparsers.add_parser("graph", help="build or inspect the transition graph (Alg. 1)")
    sub = p.add_subparsers(dest="graph_command", metavar="ACTION")
    sub.required = True
    b = sub.add_parser("build", help="isolate, cluster, bind and create-edge over a dataset",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    b.add_argument("--env", required=True,
                   help=" | ".join(ENV_NAMES))
    b.add_argument("--data", required=True, help="offline dataset directory (ha data generate)")
    b.add_argument("--entities", choices=("oracle", "dslate"), default="oracle")
    b.add_argument("--checkpoint", default=None,
                   help="dSLATE checkpoint (default: the env's shipped one)")
    b.add_argument("--out", required=True,
                   help="graph directory to write (graph.npz + graph.json): a new one, or one "
                        "holding only a graph, which is replaced as one unit")
    b.add_argument("--clusters", type=int, default=None,
                   help="K-means clusters (default: Table 7 for the env)")
    b.add_argument("--representation", choices=("attn", "s"), default=None,
                   help="state the nodes cluster (default: Table 6, attn for block-*, s for "
                        "tabletop)")
    b.add_argument("--max-episodes", type=int, default=None,
                   help="use only the first N dataset episodes")
    b.add_argument("--num-slots", type=int, default=None,
                   help="slots K (default: objects + 1 / training K)")
    b.add_argument("--iterations", type=int, default=None,
                   help="dSLATE slot iterations (default 7, Appx. B.2)")
    b.add_argument("--restarts", type=int, default=3, help="k-means++ restarts")
    b.add_argument("--max-iter", type=int, default=100, help="Lloyd iteration cap")
    b.add_argument("--support", type=finite_float, default=1.0,
                   help="precondition support: fraction of arrivals a context node must be seen "
                        "in")
    b.add_argument("--map-ridge", type=finite_float, default=None,
                   help="ridge of the per-node state -> pick/place maps, relative to "
                        "tr(Xc^T Xc) / D (default: chosen per node by leave-one-out error)")
    b.add_argument("--point-quantile", type=finite_float, default=0.02,
                   help="the maps' points stay inside this and 1 - this quantile (per axis) of "
                        "each node's points")
    b.add_argument("--seed", type=int, default=0)
    b.set_defaults(func=_build)
    s = sub.add_parser("show", help="print statistics and draw the t-SNE / mean-mask figures",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    s.add_argument("graph", help="graph directory")
    s.add_argument("--out", required=True,
                   help="directory for graph_tsne.png, node_masks.png, stats.json")
    s.add_argument("--perplexity", type=finite_float, default=30.0)
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=_show)


def _build(args) -> int:
    import json

    from ha_planner.build import build_graph
    from ha_planner.graph_files import save_graph
    from ha_planner.graph_meta import GraphConfig
    from ha_sim_bridge.dataset import OfflineDataset

    from ..eval.entity_sources import dataset_chunks

    ds = OfflineDataset(args.data)
    if ds.meta["env"] != args.env:
        raise UsageError(f"{args.data} holds {ds.meta['env']} data, not {args.env}")
    config = GraphConfig.for_env(args.env, num_clusters=args.clusters,
                                 representation=args.representation,
                                 restarts=args.restarts, max_iter=args.max_iter, seed=args.seed,
                                 precondition_support=args.support,
                                 map_ridge=args.map_ridge, point_quantile=args.point_quantile)
    chunks = dataset_chunks(ds, args.entities, args.num_slots, args.checkpoint,
                            max_episodes=args.max_episodes, iterations=args.iterations)
    meta = {"env": args.env, "entities": args.entities, "data": str(ds.root), "data_meta": ds.meta,
            "checkpoint": args.checkpoint, "num_slots": args.num_slots}
    # names the weights wherever they are copied (the planner checks it)
    if args.entities == "dslate":
        from ha_perception.api import default_checkpoint
        from ha_perception.checkpoint import weights_fingerprint

        meta["checkpoint_sha"] = weights_fingerprint(args.checkpoint
                                                     or default_checkpoint(args.env))
    graph = build_graph(chunks, config, meta)
    save_graph(graph, args.out)
    print(json.dumps(graph.statistics(), indent=2))
    print(f"graph with {graph.num_nodes} nodes and {graph.num_edges} edges written to {args.out}")
    return 0


def _show(args) -> int:
    import json
    from pathlib import Path

    from ha_planner.graph_files import load_graph

    from ..eval.plots import plot_graph, plot_node_masks

    graph = load_graph(args.graph)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stats = graph.statistics()
    write_json(out / "stats.json", stats)
    print(json.dumps(stats, indent=2))
    for path in (plot_graph(graph, out / "graph_tsne.png", args.perplexity, args.seed),
                 plot_node_masks(graph, out / "node_masks.png")):
        print(f"wrote {path}")
    return 0
