"""tabletop-rearrange's rules, one at a time, on ``--seed 1`` with oracle entities (issue 38).

    .venv/bin/python benchmarks/bench_tabletop_variants.py VARIANT [--out out/tabletop-variants]

Each variant is the grid env with one :class:`TabletopConfig` changed (the env's default config
is replaced in this process, so every step runs with ``--workers 1``): the fork's demonstration
dataset is generated (5,000 episodes of 4 objects, as the shipped graph's), the oracle graph
built on it (Table 7's 45 clusters) and HA scored on ``--seed 1`` (50 episodes x 2 seeds at 4
and 7 objects, the protocol of the env's README table; a count whose tasks cannot be drawn is
recorded as failed). Writes OUT/VARIANT/ (dataset, graph,
eval) and benchmarks/results/tabletop-variants/VARIANT.json.
"""
from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path

from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance

RESULTS = Path(__file__).resolve().parent / "results" / "tabletop-variants"


def _variants() -> dict:
    from ha_sim_bridge.envs.meshes import MeshConfig
    from ha_sim_bridge.envs.tabletop_config import FORK_PLACEMENT_AREA, PAPER_TABLE

    return {
        "paper-table": {"placement_area": PAPER_TABLE},
        "fork-area": {"placement_area": FORK_PLACEMENT_AREA},
        # the fork's mesh_scale 1.5 on robogym's normalised 0.05 m half-extent
        "fork-area-mesh-1.5": {"placement_area": FORK_PLACEMENT_AREA,
                               "meshes": MeshConfig(half_extent=0.075)},
    }


def main() -> int:
    variants = _variants()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("variant", choices=sorted(variants))
    parser.add_argument("--out", type=Path, default=Path("out/tabletop-variants"))
    parser.add_argument("--episodes", type=int, default=5000, help="dataset episodes")
    parser.add_argument("--objects", type=int, nargs="+", default=[4, 7],
                        help="object counts scored")
    args = parser.parse_args()

    from ha_lab.cli import main as ha
    from ha_sim_bridge.envs import tabletop
    from ha_sim_bridge.envs.tabletop_config import TabletopConfig

    fields = variants[args.variant]
    tabletop.TabletopConfig = functools.partial(TabletopConfig, **fields)
    root = args.out / args.variant
    data, graph, evaluated = root / "data", root / "graph", root / "eval"
    env = ["--env", "tabletop-rearrange"]
    times, failed = {}, {}
    steps = [("data", ["data", "generate", *env, "--episodes", str(args.episodes), "--objects",
                       "4", "--out", str(data), "--no-progress"]),
             ("graph", ["graph", "build", *env, "--data", str(data), "--entities", "oracle",
                        "--out", str(graph)])]
    steps += [(f"eval-{n}", ["eval", *env, "--method", "ha", "--entities", "oracle", "--graph",
                             str(graph), "--seed", "1", "--episodes", "50", "--seeds", "2",
                             "--objects", str(n), "--workers", "1", "--no-progress", "--append",
                             "--out", str(evaluated)]) for n in args.objects]
    for name, argv in steps:
        if name == "data" and (data / "meta.json").exists():
            continue  # resumed: the dataset is there
        start = time.perf_counter()
        if ha(argv) != 0:
            if not name.startswith("eval"):
                raise SystemExit(f"ha {' '.join(argv[:2])} failed for variant {args.variant}")
            failed[name[5:]] = "ha eval failed (its line above says why)"
        times[name] = round(time.perf_counter() - start, 1)
    rows = json.loads((evaluated / "results.json").read_text())
    result = {"variant": args.variant, "config": {k: repr(v) for k, v in fields.items()},
              "success": {str(r["objects"]): r["mean"] for r in rows}, "failed": failed,
              "action_statuses": {str(r["objects"]): r.get("action_statuses") for r in rows},
              "wall_s": times, **provenance()}
    RESULTS.mkdir(parents=True, exist_ok=True)
    write_json(RESULTS / f"{args.variant}.json", result)
    print(json.dumps(result["success"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
