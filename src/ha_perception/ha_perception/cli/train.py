"""``ha train``: dSLATE training on an offline dataset (resumable).

Heavy imports (torch) stay inside the run function so that ``ha --help`` starts fast.
"""
from __future__ import annotations

import argparse
import shlex

from ha_msgs_py.envs import ENV_NAMES
from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import add_flags, flag_values

from ..training.config import BOOKKEEPING, BUDGET, OPT, TrainConfig

__all__ = ["register"]


def register(subparsers) -> None:
    """Add ``train`` to the ``ha`` command."""
    p = subparsers.add_parser("train", help="train dSLATE on an offline dataset (resumable)",
                              description="Train dSLATE (paper App. B.1). Rerun the same command "
                                          "to resume.")
    p.add_argument("--env", required=True, choices=ENV_NAMES)
    p.add_argument("--data", required=True, help="dataset directory from `ha data generate`")
    p.add_argument("--config", default="cpu", choices=("paper", "cpu"),
                   help="named preset (default: cpu)")
    p.add_argument("--out", required=True,
                   help="run directory (checkpoints, config.json, metrics.csv)")
    p.add_argument("--val", help="held-out dataset (default: DATA-val if it exists)")
    p.add_argument("--gen",
                   help="generalisation dataset, e.g. 7 objects (default: ENV-7-val beside DATA)")
    groups = {BUDGET: p.add_argument_group("budget (the first reached stops training)"),
              OPT: p.add_argument_group("optimisation (defaults from the preset)"),
              BOOKKEEPING: p.add_argument_group("bookkeeping")}
    add_flags(p, TrainConfig, groups=groups)  # every TrainConfig field; None: the preset's value
    groups[OPT].add_argument(
        "--model", action="append", metavar="KEY=VALUE", dest="model_overrides",
        help="change one field of the preset's model config, e.g. spatial.rel_hidden=0 "
             "(repeatable)")
    groups[BOOKKEEPING].add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run_train)


def run_train(args: argparse.Namespace) -> int:
    from ..training.train import train
    from ..training.videos import dataset_env

    meta_env = dataset_env(args.data)
    if meta_env != args.env:
        raise UsageError(f"--env {args.env} but {args.data} holds {meta_env} data")
    overrides = flag_values(args, TrainConfig)
    command = _command_line(args)
    weights = train(args.data, args.out, args.config, args.env, overrides, args.val, args.gen,
                    progress=not args.no_progress, command=command,
                    model_overrides=args.model_overrides)
    print(f"weights: {weights}")
    return 0


def _command_line(args: argparse.Namespace) -> str:
    """The ``ha train`` command that reproduces (or resumes) this run, recorded in config.json."""
    words = ["ha", "train"]
    for key, value in vars(args).items():
        if key in ("func", "command") or value is None or value is False:  # 0 is a value
            continue
        flag = "--model" if key == "model_overrides" else "--" + key.replace("_", "-")
        for item in value if isinstance(value, list) else [value]:
            words += [flag] if item is True else [flag, str(item)]
    return " ".join(shlex.quote(w) for w in words)
