"""A checkpoint's inference settings, variant by variant, on ``--seed 1`` (run by hand; how a
shipped checkpoint's settings are chosen, issue 38).

    .venv/bin/python benchmarks/bench_inference_settings.py --env tabletop-rearrange \\
        --variant "base=" --variant "colour=spatial.align_colour=10,spatial.align_area=2" \\
        [--checkpoint DIR] [--graph DIR] [--objects 4 7] [--tasks 100] [--out out/settings]

Each variant is the checkpoint's weights with its config's model section changed by the listed
``KEY=VALUE`` overrides (as ``ha train --model``), written as a scratch checkpoint under OUT.
Per variant and object count: Alg. 2's align on ``--tasks`` evaluation tasks of ``--seed 1``
(``evaluate.align_on_tasks``: the current and goal image of env resets, K = objects + 1). With
``--graph``: also HA's score on dSLATE entities from that variant, ``ha eval --seed 1 --episodes
20 --seeds 5`` with the paper and the extended preset. A variant whose identity features widen z
uses a copy of the graph whose recorded z width is the variant's (Alg. 1 reads no z; the nodes
and edges are the graph's). Writes benchmarks/results/inference-settings-<env>.json (rows of
other variants already there are kept).
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from bench_control import shown  # a path as results files keep it (repository-relative)

from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance

RESULTS = Path(__file__).resolve().parent / "results"


def scratch_checkpoint(source: Path, overrides: list[str], out: Path) -> Path:
    """``source``'s weights under ``out`` with its model config changed by ``overrides``."""
    from ha_perception import checkpoint as ckpt
    from ha_perception.config import config_to_dict, model_config_from_dict, override_model

    meta = ckpt.read_config(source)
    cfg = model_config_from_dict(meta["model"], ckpt.FORMATS[meta["format"]])
    cfg = override_model(cfg, overrides)
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(ckpt.resolve_weights(source), out / "model.pt")
    write_json(out / ckpt.CONFIG, {**meta, "format": ckpt.FORMAT, "model": config_to_dict(cfg)})
    return out


def graph_for(graph: Path, z_width: int, out: Path) -> Path:
    """``graph``, or a copy of it that records z of width ``z_width``."""
    data = json.loads((graph / "graph.json").read_text())
    widths = data["meta"].get("entity_widths") or {}
    if widths.get("z", z_width) == z_width:
        return graph
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(graph / "graph.npz", out / "graph.npz")
    meta = {**data["meta"], "entity_widths": {**widths, "z": z_width}}
    write_json(out / "graph.json", {**data, "meta": meta})
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--checkpoint", type=Path, help="default: the shipped one")
    parser.add_argument("--variant", action="append", required=True,
                        help="LABEL=KEY=VALUE,KEY=VALUE (LABEL= alone: the checkpoint as it is)")
    parser.add_argument("--graph", type=Path, help="score HA too, on this graph")
    parser.add_argument("--objects", type=int, nargs="+", default=[4, 7])
    parser.add_argument("--tasks", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("out/inference-settings"))
    parser.add_argument("--results", type=Path,
                        help="results file (default: benchmarks/results/"
                             "inference-settings-ENV.json; an existing one gains these rows)")
    args = parser.parse_args()

    from ha_lab.cli import main as ha
    from ha_perception.api import Perception, default_checkpoint
    from ha_perception.training.evaluate import align_on_tasks

    source = args.checkpoint or default_checkpoint(args.env)
    rows = []
    for spec in args.variant:
        label, _, rest = spec.partition("=")
        overrides = [item for item in rest.split(",") if item]
        directory = scratch_checkpoint(source, overrides, args.out / label / "checkpoint")
        perception = Perception.from_checkpoint(directory, device="cpu")
        row = {"variant": label, "overrides": overrides, "align": {}, "ha": {}}
        for n in args.objects:
            row["align"][str(n)] = align_on_tasks(perception, args.env, n, args.tasks,
                                                  seed=args.seed)["align"]
        if args.graph:
            graph = graph_for(args.graph, perception.z_dim, args.out / label / "graph")
            for preset in ("paper", "extended"):
                out = args.out / label / f"eval-{preset}"
                argv = ["eval", "--env", args.env, "--method", "ha", "--entities", "dslate",
                        "--checkpoint", str(directory), "--graph", str(graph), "--preset",
                        preset, "--seed", str(args.seed), "--episodes", "20", "--seeds", "5",
                        "--objects", *map(str, args.objects), "--workers", "1",
                        "--no-progress", "--out", str(out)]
                if ha(argv) != 0:
                    raise SystemExit(f"ha eval failed for variant {label}")
                scores = json.loads((out / "results.json").read_text())
                row["ha"][preset] = {str(r["objects"]): r["mean"] for r in scores}
        print(json.dumps(row), flush=True)
        rows.append(row)
    path = args.results or RESULTS / f"inference-settings-{args.env}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    earlier = json.loads(path.read_text())["rows"] if path.exists() else []
    mine = {r["variant"] for r in rows}
    write_json(path, {"env": args.env, "checkpoint": shown(source), "seed": args.seed,
                      "tasks": args.tasks,
                      "rows": [r for r in earlier if r["variant"] not in mine] + rows,
                      **provenance()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
