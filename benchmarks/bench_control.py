#!/usr/bin/env python3
"""Benchmark action selection (Alg. 2: align + select-constraint + bind) at 7 objects.

    .venv/bin/python benchmarks/bench_control.py [--graph DIR ...] [--repeats 2000]
                                                [--out benchmarks/results/control.json]

For each shipped oracle graph (or the ``--graph`` directories), real env scenes with 7 objects
are turned into oracle entities once (entity extraction is not timed: it is perception's cost),
then ``HAPolicy.act`` is timed over ``--repeats`` calls per preset (paper, extended), cycling
through the scenes. Reported: median, p90 and p99 microseconds per call.
"""
import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from ha_msgs_py.fields import doc_summary
from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance
from ha_msgs_py.vocabulary import PRESETS

os.environ.setdefault("MUJOCO_GL", "egl")


ROOT = Path(__file__).resolve().parents[1]


def shown(path: Path) -> str:
    """A path as results files keep it: relative to the repository root when it lies inside."""
    path = Path(path).resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def scenes(env_name: str, n: int, count: int):
    from ha_lab.eval.entity_sources import OracleSource
    from ha_sim_bridge.envs import make_env

    env = make_env(env_name, num_objects=n)
    out = []
    try:
        for seed in range(count):
            obs, info = env.reset(seed=seed)
            src = OracleSource()
            out.append(src(obs, info))
    finally:
        env.close()
    return out


def bench(graph_dir: Path, repeats: int, objects: int) -> list[dict]:
    from ha_planner.control import ControlConfig, HAPolicy
    from ha_planner.graph_files import load_graph

    graph = load_graph(graph_dir)
    env = graph.meta.env
    pairs = scenes(env, objects, 20)
    rows = []
    for preset in PRESETS:
        policy = HAPolicy(graph, ControlConfig.for_env(env, preset, graph.meta.entities),
                          random_action=lambda: np.zeros(6, np.float32), seed=0)
        for cur, goal in pairs[:5]:  # warm-up (imports, caches)
            policy.act(cur, goal)
        times = np.empty(repeats)
        for r in range(repeats):
            cur, goal = pairs[r % len(pairs)]
            t0 = time.perf_counter()
            policy.act(cur, goal)
            times[r] = time.perf_counter() - t0
        us = times * 1e6
        rows.append({"env": env, "graph": shown(graph_dir), "nodes": graph.num_nodes,
                     "preset": preset,
                     "objects": objects, "repeats": repeats,
                     "median_us": round(float(np.median(us)), 1),
                     "p90_us": round(float(np.percentile(us, 90)), 1),
                     "p99_us": round(float(np.percentile(us, 99)), 1)})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> int:
    from ha_planner.shipped import GRAPH_ROOT

    p = argparse.ArgumentParser(description=doc_summary(__doc__))
    p.add_argument("--graph", nargs="+", default=None,
                   help="graph directories (default: shipped oracle graphs)")
    p.add_argument("--repeats", type=int, default=2000)
    p.add_argument("--objects", type=int, default=7)
    p.add_argument("--out", default="benchmarks/results/control.json")
    args = p.parse_args()
    graphs = [Path(g) for g in args.graph] if args.graph else sorted(GRAPH_ROOT.glob("*-oracle"))
    if not graphs:
        raise SystemExit("no graphs to benchmark; build one with `ha graph build` or pass --graph")
    rows = [r for g in graphs for r in bench(g, args.repeats, args.objects)]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, {"provenance": provenance(), "rows": rows})  # a NaN refused, not written
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
