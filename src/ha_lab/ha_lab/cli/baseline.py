"""``ha baseline``: prepare the paper's baselines (App. C) for ``ha eval``.

    ha baseline train --method bc --env block-rearrange --data data/block-rearrange-4 \\
        --out src/ha_lab/ha_lab/data/baselines/block-rearrange/bc --steps 20000
    ha baseline build-mgs --env block-rearrange --entities oracle --data data/block-rearrange-4

``train`` fits BC or IQL on hindsight-relabelled videos; ``build-mgs`` binds the dataset's entity
sets to HA's clusters and writes MGS's monolithic graph. rand and mpc need no preparation (mpc
uses the dSLATE checkpoint directly). ``report`` puts merged ``ha eval`` results next to the
paper's Tables 1-4, with each method's wall time per episode.
"""
from __future__ import annotations

import shlex
import sys
from pathlib import Path

from ha_msgs_py.envs import DEFAULT_ENV
from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import action_parsers, add_flags, bounded_int, flag_values
from ha_msgs_py.files import atomic_write_text, make_dir
from ha_msgs_py.vocabulary import ENTITY_SOURCES

from ..baselines.offline_rl import METHODS, OfflineRLConfig


def register(subparsers) -> None:
    add = action_parsers(subparsers, "baseline", "train the BC / IQL baselines (App. C)")
    t = add("train", "train BC or IQL on hindsight-relabelled dataset videos")
    t.add_argument("--method", choices=METHODS, required=True)
    t.add_argument("--env", default=DEFAULT_ENV, help="env whose action box scales the actions")
    t.add_argument("--data", required=True, help="offline dataset directory (ha data generate)")
    t.add_argument("--out", required=True,
                   help="checkpoint directory (config.json, policy.pt, log.csv)")
    t.add_argument("--steps", type=bounded_int(1, 10**12), required=True, help="gradient steps")
    t.add_argument("--videos", type=bounded_int(0, 10**9), default=0,
                   help="use the first N videos only (0 = all)")
    add_flags(t.add_argument_group("hyperparameters (OfflineRLConfig)"), OfflineRLConfig,
              defaults=True, skip=("method",))
    t.add_argument("--threads", type=bounded_int(1, 1024), default=1, help="torch CPU threads")
    t.add_argument("--save-every", type=bounded_int(1, 10**12), default=2000,
                   help="checkpoint every N steps")
    t.add_argument("--full", action="store_true",
                   help="also write model.pt (all modules and optimisers)")
    t.set_defaults(func=_train)
    m = add("build-mgs", "build MGS's monolithic graph over HA's clusters")
    m.add_argument("--env", default=DEFAULT_ENV)
    m.add_argument("--entities", choices=ENTITY_SOURCES, default=ENTITY_SOURCES[0])
    m.add_argument("--data", default=None,
                   help="offline dataset directory (default: the one HA's graph was built on)")
    m.add_argument("--graph", default=None,
                   help="HA graph directory (default: the shipped one for env/entities)")
    m.add_argument("--checkpoint", default=None,
                   help="dSLATE checkpoint (default: the HA graph's, else shipped)")
    m.add_argument("--num-slots", type=bounded_int(1, 128), default=None,
                   help="slots K (default: the HA graph's)")
    m.add_argument("--episodes", type=bounded_int(1, 10**9), default=None,
                   help="use the first N videos (default: all)")
    m.add_argument("--out", default=None,
                   help="output directory (default: data/baselines/<env>/mgs-<entities>)")
    m.add_argument("--threads", type=bounded_int(1, 1024), default=1,
                   help="torch CPU threads (dslate)")
    m.set_defaults(func=_build_mgs)
    r = add("report", "HA and the baselines next to the paper's tables, with s/episode")
    r.add_argument("results", nargs="+",
                   help="results.json files of `ha eval` runs (rows are merged)")
    r.add_argument("--out", required=True,
                   help="the markdown file to write (e.g. OUT/comparison.md)")
    r.set_defaults(func=_report)


def _train(args) -> int:
    import numpy as np
    import torch

    from ha_sim_bridge.dataset import OfflineDataset
    from ha_sim_bridge.envs import make_env

    from ..baselines.offline_rl import train

    torch.set_num_threads(args.threads)
    dataset = OfflineDataset(args.data)
    if dataset.meta["env"] != args.env:
        raise UsageError(f"{args.data} was generated on {dataset.meta['env']}, not {args.env}")
    cfg = OfflineRLConfig(method=args.method,
                          **flag_values(args, OfflineRLConfig, skip=("method",)))
    env = make_env(args.env, num_objects=int(dataset.meta["num_objects"]))
    low, high = env.action_space.low, env.action_space.high
    env.close()
    stop = args.videos or None
    arrays = dataset.load(["images", "actions"], 0, stop)
    command = "ha " + " ".join(shlex.quote(a)
                               for a in sys.argv[1:]) if sys.argv[1:] else "ha baseline train"
    out = make_dir(args.out)
    atomic_write_text(out / "command.txt", command + "\n")
    record = {"env": args.env, "dataset": str(args.data), "command": command,
              "threads": args.threads}
    print(f"training {args.method} on {len(arrays['images'])} videos for {args.steps} steps -> "
          f"{out}")
    train(cfg, arrays["images"], arrays["actions"].astype(np.float32), low, high, args.steps, out,
          save_every=args.save_every, full=args.full, record=record)
    print(f"wrote {out}/config.json, policy.pt, log.csv")
    return 0


def _build_mgs(args) -> int:
    import time

    from ha_planner.graph_files import load_graph
    from ha_planner.shipped import default_graph_dir
    from ha_sim_bridge.dataset import OfflineDataset

    from ..baselines.mgs import build_mgs_graph, default_mgs_dir, ha_graph_checksum
    from ..eval.entity_sources import dataset_chunks

    if args.entities == "dslate":
        import torch

        torch.set_num_threads(args.threads)
    ha_dir = Path(args.graph) if args.graph else default_graph_dir(args.env, args.entities)
    ha_graph = load_graph(ha_dir)
    data = args.data or ha_graph.meta.data
    if not data:
        raise UsageError(f"{ha_dir} does not record its dataset; pass --data")
    dataset = OfflineDataset(data)
    if dataset.meta["env"] != args.env:
        raise UsageError(f"{data} was generated on {dataset.meta['env']}, not {args.env}")
    start = time.perf_counter()
    # the same entities as HA's graph: its checkpoint and slot count unless overridden
    checkpoint = args.checkpoint or ha_graph.meta.checkpoint
    num_slots = args.num_slots or ha_graph.meta.num_slots
    chunks = dataset_chunks(dataset, args.entities, num_slots, checkpoint,
                            max_episodes=args.episodes)
    graph = build_mgs_graph(ha_graph, chunks())
    out = Path(args.out) if args.out else default_mgs_dir(args.env, args.entities)
    command = "ha " + " ".join(shlex.quote(a)
                               for a in sys.argv[1:]) if sys.argv[1:] else "ha baseline build-mgs"
    graph.save(out, {"env": args.env, "entities": args.entities, "dataset": str(data),
                     "videos": int(args.episodes or len(dataset)), "ha_graph": _relative(ha_dir),
                     "checkpoint": checkpoint and _relative(Path(checkpoint)),
                     "num_slots": num_slots,
                     "ha_graph_sha256": ha_graph_checksum(ha_dir), "command": command,
                     "build_seconds": round(time.perf_counter() - start, 1)})
    print(f"MGS graph: {graph.num_nodes} entity-set nodes, {graph.num_edges} edges -> {out}")
    return 0


def _report(args) -> int:
    import json

    from ..reports.comparison import write_comparison

    rows = []
    for path in args.results:
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise OSError(f"cannot read results {path}: {exc}") from None
        found = doc.get("rows") if isinstance(doc, dict) else doc
        if not isinstance(found,
                          list) or not all(isinstance(r, dict) and "method" in r for r in found):
            raise UsageError(f"{path} holds no result rows (a list, or an object with 'rows')")
        rows.extend(found)
    print(f"{len(rows)} rows -> {write_comparison(rows, args.out)}")
    return 0


def _relative(path: Path) -> str:
    """``path`` relative to the working directory when it lies below it (portable records)."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)
