"""``ha data generate | info | import``: write, inspect and import the offline dataset (see
ha_sim_bridge.dataset). The lab's, not the sim bridge's: ``generate`` runs its shards on any
executor (``--executor process|ray|slurm``, ha_lab.executors), which the sim bridge takes as a
plain ``map_shards`` callable; ``import`` reads demonstrations recorded elsewhere (a rosbag2
bag: ha_lab.bag_import; a LeRobot v3.0 dataset: ha_lab.lerobot_import) and ``export`` writes a
dataset as a LeRobot v3.0 one (ha_lab.lerobot_export)."""
from __future__ import annotations

import json

from ha_msgs_py.envs import ENV_NAMES
from ha_msgs_py.fields import action_parsers, add_flags, bounded_int, flag_values
from ha_sim_bridge.dataset_checks import COLLECTORS, META_LIMITS

from .execution import add_executor_flags, executor_from


def register(subparsers) -> None:
    add = action_parsers(subparsers, "data", "generate or inspect an offline dataset")
    g = add("generate", "write pick-and-place videos (resumable: rerun to finish)")
    g.add_argument("--env", required=True, choices=ENV_NAMES)
    # the ranges meta.json is held to (dataset_checks.META_LIMITS)
    g.add_argument("--episodes", type=bounded_int(*META_LIMITS["episodes"]), default=5000,
                   help="number of videos")
    g.add_argument("--objects", type=bounded_int(*META_LIMITS["num_objects"]), default=4,
                   help="objects per scene")
    g.add_argument("--length", type=bounded_int(*META_LIMITS["episode_length"]), default=5,
                   help="frames per video")
    g.add_argument("--seed", type=bounded_int(*META_LIMITS["seed"]), default=0,
                   help="dataset seed (episode i uses seed (seed, i))")
    g.add_argument("--shard-size", type=bounded_int(*META_LIMITS["shard_size"]), default=250,
                   help="episodes per HDF5 shard")
    g.add_argument("--image-size", type=bounded_int(*META_LIMITS["image_size"]), default=None,
                   help="image side (env default if unset)")
    g.add_argument("--collector", choices=COLLECTORS, default=None,
                   help="how each move is chosen: random moves, or each object straight to its "
                        "goal (default: the env's; demonstration on tabletop-rearrange)")
    g.add_argument("--out", required=True, help="output directory")
    g.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar")
    add_executor_flags(g, workers=1)
    g.set_defaults(func=_generate)
    i = add("info", "print a dataset's metadata and verify every shard in full (exit status 2 "
                    "naming the broken shards)")
    i.add_argument("path")
    i.set_defaults(func=_info)
    _register_import(add)


def _register_import(add) -> None:
    from ..bag_import import BagImportConfig

    m = add("import", "write a dataset of demonstrations recorded elsewhere: a rosbag2 bag of "
                      "images and pick-and-place actions, or a LeRobot v3.0 dataset (written "
                      "whole, or nothing)")
    source = m.add_mutually_exclusive_group(required=True)
    source.add_argument("--bag", help="rosbag2 bag directory (MCAP or sqlite3 storage)")
    source.add_argument("--lerobot", help="LeRobot v3.0 dataset directory whose action is HA's "
                                          "(w, Δw) (--env, --objects and --shard-size apply "
                                          "where it has no meta/ha_dataset.json)")
    m.add_argument("--out", required=True, help="dataset directory to write (new or empty)")
    add_flags(m.add_argument_group("bag (defaults read a bag of `ha demo --record`)"),
              BagImportConfig, defaults=True)
    m.set_defaults(func=_import)
    x = add("export", "write a dataset as a LeRobot v3.0 dataset (parquet, PNG frames)")
    x.add_argument("path", help="dataset directory")
    x.add_argument("--format", required=True, choices=("lerobot",))
    x.add_argument("--out", required=True, help="directory to write (new or empty)")
    x.add_argument("--fps", type=bounded_int(1, 1000), default=1,
                   help="frames per second info.json states (a frame is one pick-and-place)")
    x.add_argument("--task", default=None, help="the episodes' task string")
    x.set_defaults(func=_export)


def _generate(args) -> int:
    from ha_sim_bridge.dataset import generate

    from ..executors import run_units

    executor = None if args.executor == "process" and args.workers <= 1 else executor_from(
        args, args.workers)

    def map_shards(make, indices):
        names = [f"shard-{i:05d}" for i in indices]
        for j, data in run_units(executor, make, indices, names, desc=f"data {args.env}",
                                 progress=args.progress):
            yield indices[j], data

    try:
        ds = generate(args.env, args.out, episodes=args.episodes, num_objects=args.objects,
                      episode_length=args.length, seed=args.seed, shard_size=args.shard_size,
                      image_size=args.image_size, collector=args.collector,
                      progress=args.progress, map_shards=map_shards if executor else None)
    finally:
        if executor is not None:
            executor.close()
    print(f"{len(ds)} episodes in {ds.root}")
    return 0


def _info(args) -> int:
    import sys

    from ha_sim_bridge.dataset import OfflineDataset

    ds = OfflineDataset(args.path)
    print(json.dumps(ds.meta, indent=2))
    unchecked = ds.verify()  # raises naming every broken shard
    note = (f"; {len(unchecked)} written before checksums (layout and values checked only)"
            if unchecked else " (fletcher32 checksums)")
    print(f"{ds.root}: {ds.num_shards} shards verified in full{note}", file=sys.stderr)
    return 0


def _import(args) -> int:
    from ..bag_import import BagImportConfig, import_bag

    config = BagImportConfig(**flag_values(args, BagImportConfig))
    if args.lerobot:
        from ..lerobot_import import import_lerobot

        _, said = import_lerobot(args.lerobot, args.out, config.env, config.objects,
                                 config.shard_size)
    else:
        _, said = import_bag(args.bag, args.out, config)
    print(said)
    return 0


def _export(args) -> int:
    from ..lerobot_export import export_lerobot

    print(export_lerobot(args.path, args.out, fps=args.fps, task=args.task))
    return 0
