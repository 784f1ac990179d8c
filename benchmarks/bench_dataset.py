"""Dataset generation speed: episodes/s per env (run by hand).

    .venv/bin/python benchmarks/bench_dataset.py [--episodes 500] [--envs block-rearrange ...]

Prints the figures and writes benchmarks/results/dataset.json. The issue's goal: all 5000
4-object block-rearrange episodes in <= 5 min on the 2-core CPU machine.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from ha_msgs_py.envs import ENV_NAMES
from ha_msgs_py.provenance import provenance

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    from ha_sim_bridge.dataset import generate

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--objects", type=int, default=4)
    p.add_argument("--envs", nargs="+", default=list(ENV_NAMES))
    args = p.parse_args()
    rows = []
    for env in args.envs:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            generate(env, Path(tmp) / "d", episodes=args.episodes, num_objects=args.objects,
                     progress=False)
            wall = time.perf_counter() - t0
        row = {"env": env, "episodes": args.episodes, "objects": args.objects,
               "wall_s": round(wall, 2), "episodes_per_s": round(args.episodes / wall, 1),
               "projected_5000_s": round(5000 * wall / args.episodes, 1)}
        print(json.dumps(row))
        rows.append(row)
    out = Path(__file__).parent / "results" / "dataset.json"
    machine = f"{platform.machine()} {os.cpu_count()} cpus"
    out.write_text(json.dumps({"machine": machine, "provenance": provenance(), "rows": rows},
                              indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
