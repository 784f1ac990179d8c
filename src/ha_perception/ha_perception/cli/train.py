"""``ha train``: dSLATE training on an offline dataset (resumable).

Heavy imports (torch) stay inside the run function so that ``ha --help`` starts fast.
"""
from __future__ import annotations

import argparse
import shlex

from ha_msgs_py.errors import UsageError

from . import ENVS

__all__ = ["register"]


def register(subparsers) -> None:
    """Add ``train`` to the ``ha`` command."""
    p = subparsers.add_parser("train", help="train dSLATE on an offline dataset (resumable)",
                              description="Train dSLATE (paper App. B.1). Rerun the same command to resume.")
    p.add_argument("--env", required=True, choices=ENVS)
    p.add_argument("--data", required=True, help="dataset directory from `ha data generate`")
    p.add_argument("--config", default="cpu", choices=("paper", "cpu"), help="named preset (default: cpu)")
    p.add_argument("--out", required=True, help="run directory (checkpoints, config.json, metrics.csv)")
    p.add_argument("--val", help="held-out dataset (default: DATA-val if it exists)")
    p.add_argument("--gen", help="generalisation dataset, e.g. 7 objects (default: ENV-7-val beside DATA)")
    budget = p.add_argument_group("budget (the first reached stops training)")
    budget.add_argument("--steps", type=int)
    budget.add_argument("--minutes", type=float, help="training wall-clock minutes")
    budget.add_argument("--epochs", type=int)
    opt = p.add_argument_group("optimisation (defaults from the preset)")
    opt.add_argument("--batch-size", type=int, help="videos per step and process")
    opt.add_argument("--lr", type=float)
    opt.add_argument("--warmup-steps", type=int)
    opt.add_argument("--pred-weight", type=float)
    opt.add_argument("--consistency-weight", type=float)
    opt.add_argument("--identity-weight", type=float,
                     help="weight of the identity (align) InfoNCE term; 0 = the paper's losses")
    opt.add_argument("--identity-temperature", type=float)
    opt.add_argument("--track-weight", type=float,
                     help="spatial slots: weight of the term that trains the dynamics toward the next frame's slots")
    opt.add_argument("--independent-steps", type=int, help="first steps on independent frames (no dynamics)")
    opt.add_argument("--model", action="append", metavar="KEY=VALUE", dest="model_overrides",
                     help="change one field of the preset's model config, e.g. spatial.rel_hidden=0 (repeatable)")
    opt.add_argument("--init", help="fine-tune: start from this checkpoint's weights (same model config)")
    opt.add_argument("--seed", type=int)
    run = p.add_argument_group("bookkeeping")
    run.add_argument("--eval-interval", type=int, help="steps between held-out evaluations")
    run.add_argument("--eval-episodes", type=int, help="held-out videos per evaluation")
    run.add_argument("--checkpoint-minutes", type=float)
    run.add_argument("--threads", type=int, help="torch threads per process")
    run.add_argument("--device", help="auto (CUDA when there is one, default) | cpu | cuda | cuda:N")
    run.add_argument("--precision", choices=("auto", "fp32", "bf16"),
                     help="auto: bf16 autocast on CUDA, fp32 on the CPU (default)")
    run.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run_train)


def run_train(args: argparse.Namespace) -> int:
    from ha_sim_bridge.dataset import OfflineDataset

    from ..train import train

    meta_env = OfflineDataset(args.data).meta.get("env")
    if meta_env != args.env:
        raise UsageError(f"--env {args.env} but {args.data} holds {meta_env} data")
    overrides = {k: getattr(args, k) for k in (
        "steps", "minutes", "epochs", "batch_size", "lr", "warmup_steps", "pred_weight",
        "consistency_weight", "identity_weight", "identity_temperature", "track_weight", "independent_steps", "init",
        "seed",
        "eval_interval", "eval_episodes", "checkpoint_minutes", "threads", "device", "precision")}
    command = _command_line(args)
    weights = train(args.data, args.out, args.config, args.env, overrides, args.val, args.gen,
                    progress=not args.no_progress, command=command, model_overrides=args.model_overrides)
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
