#!/usr/bin/env python3
"""Benchmark graph building (Alg. 1): time vs number of transitions and number of clusters.

    .venv/bin/python benchmarks/bench_graph.py [--transitions 10000 25000 50000 100000]
        [--clusters 16 30 64] [--out benchmarks/results/graph.json]

Buffers are synthetic grid-rearrangement videos (``ha_lab.eval.synthetic``: 4 objects on a 4x4
grid, 16x16 attention tokens, T = 5 as the paper's dataset), built in memory so that only
Alg. 1 is timed (isolate, cluster, bind, create-edge, preconditions, node maps):

* ``attn-exact``: oracle-like masks that repeat exactly (K-means collapses them first);
* ``attn-noisy``: masks blurred like a learned encoder's (the IoU Lloyd loop does the work);
* ``s-noisy``: noisy 3-d states clustered with scikit-learn (squared Euclidean, Table 6).

The transition sweep uses Table 7's 30 clusters; the cluster sweep uses 50k transitions.
"""
import argparse
import json
import platform
import time
from pathlib import Path

from ha_lab.eval.synthetic import GridWorld
from ha_msgs_py.fields import doc_summary
from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance
from ha_planner.build import build_graph_from_arrays
from ha_planner.graph_meta import GraphConfig

CASES = {"attn-exact": ("attn", 0.0), "attn-noisy": ("attn", 0.05), "s-noisy": ("s", 0.02)}


def time_build(transitions: int, clusters: int, case: str) -> dict:
    rep, noise = CASES[case]
    episodes = transitions // 4
    ent, actions, moved = GridWorld().videos(episodes, 4, noise=noise, seed=0)
    t0 = time.perf_counter()
    g = build_graph_from_arrays(ent, actions,
                                GraphConfig(representation=rep, num_clusters=clusters),
                                moved=moved, slot_is_object=True)
    seconds = time.perf_counter() - t0
    return {"case": case, "transitions": episodes * 4, "clusters": clusters,
            "seconds": round(seconds, 2),
            "nodes": g.num_nodes, "edges": g.num_edges,
            "kmeans_iterations": g.meta.kmeans_iterations,
            "isolate_accuracy": g.meta.isolate_accuracy}


def main() -> int:
    p = argparse.ArgumentParser(description=doc_summary(__doc__))
    p.add_argument("--transitions", type=int, nargs="+", default=[10_000, 25_000, 50_000, 100_000])
    p.add_argument("--clusters", type=int, nargs="+", default=[16, 30, 64])
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    p.add_argument("--out", default="benchmarks/results/graph.json")
    args = p.parse_args()
    rows = []
    for case in args.cases:
        for n in args.transitions:
            rows.append(time_build(n, 30, case))
            print(json.dumps(rows[-1]), flush=True)
        for m in args.clusters:
            if m != 30:
                rows.append(time_build(50_000, m, case))
                print(json.dumps(rows[-1]), flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    machine = platform.processor() or platform.machine()
    write_json(out, {"machine": machine, "provenance": provenance(), "rows": rows})
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
