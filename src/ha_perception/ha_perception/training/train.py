"""Training of dSLATE over whole videos (paper App. B.1), resumable, single process or DDP.

``train(...)`` is what ``ha train`` runs. Launched by ``torchrun`` (WORLD_SIZE > 1) it trains
data-parallel over gloo (CPU) or NCCL (GPU); rank 0 evaluates, logs and checkpoints.

Resuming: a run directory that already holds ``checkpoint.pt`` continues from it, provided the
configuration matches (else a CheckpointError); metric rows logged after that checkpoint are
dropped so that the CSV stays consistent with the weights.
"""
from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path
from typing import Any

import torch

from ha_msgs_py.errors import UsageError
from ha_msgs_py.files import atomic_write_text, json_text, make_dir

from .. import checkpoint as ckpt
from ..config import (
    ConfigError,
    ModelConfig,
    config_to_dict,
    model_config_from_dict,
    named_config,
    override_model,
)
from ..device import ddp_backend, resolve_device
from ..spatial.config import SpatialSlotsConfig
from .config import TrainConfig
from .videos import EVAL_KEYS, VideoSet, dataset_env, load_videos

__all__ = ["build_configs", "train"]


def _distributed(device: torch.device) -> tuple[int, int, bool]:
    """(rank, world size, whether this call created the process group) from torchrun's env.

    The backend follows the device the model trains on (NCCL for CUDA, gloo for the CPU), not
    whether this host happens to have a GPU.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, False
    import torch.distributed as dist

    created = not dist.is_initialized()
    if created:
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(ddp_backend(device))
    return dist.get_rank(), world, created


def _sibling(data: Path, name: str) -> Path | None:
    path = data.parent / name
    return path if (path / "meta.json").is_file() else None


def _eval_sets(data: Path, val: str | None, gen: str | None, tc: TrainConfig,
               env: str) -> dict[str, VideoSet]:
    """The 4-object held-out set (``--val`` or ``DATA-val``) and the generalisation set."""
    sets = {}
    val_path = Path(val) if val else _sibling(data, data.name + "-val")
    if val_path is not None:
        sets["val"] = load_videos(val_path, EVAL_KEYS, 0, tc.eval_episodes)
    gen_path = Path(gen) if gen else _sibling(data, f"{env}-7-val")
    if gen_path is not None:
        sets["gen"] = load_videos(gen_path, EVAL_KEYS, 0, tc.eval_episodes)
    return sets


def _run_meta(config_name: str, env: str, model_cfg, tc: TrainConfig,
              sources: dict) -> dict[str, Any]:
    return {"format": ckpt.FORMAT, "config_name": config_name, "env": env,
            "model": config_to_dict(model_cfg), "train": config_to_dict(tc), "data": sources}


#: training options a resumed run may change: budgets, bookkeeping and where it runs
RESUMABLE = ("steps", "minutes", "epochs", "eval_interval", "checkpoint_minutes", "threads",
             "device", "precision")


def _stored_model(out: Path) -> ModelConfig | None:
    """The model config a run dir was started with, read as its format implies (None: a new
    run)."""
    if not (out / ckpt.CONFIG).exists():
        return None
    old = ckpt.read_config(out)
    try:
        return model_config_from_dict(old["model"], ckpt.FORMATS[old["format"]])
    except ConfigError as exc:
        raise ckpt.CheckpointError(f"{out / ckpt.CONFIG}: {exc}") from None


def _check_resume(out: Path, meta: dict[str, Any]) -> None:
    """A run dir with a checkpoint must have been started with the same model and optimisation.

    Both sides are compared as this code reads them: fields a later format added take the values
    the older file implies, and training options added since take their defaults. A run dir that
    never wrote a checkpoint holds nothing to resume: any configuration may start over in it.
    """
    if not (out / ckpt.TRAINING_STATE).exists():
        return
    stored = _stored_model(out)
    if stored is None:
        return
    old = ckpt.read_config(out)
    defaults = config_to_dict(TrainConfig())
    same_model = config_to_dict(stored) == meta["model"]
    same_run = all(old.get(k) == meta[k] for k in ("config_name", "env"))
    keys = [k for k in meta["train"] if k not in RESUMABLE]
    same_train = all(old["train"].get(k, defaults[k]) == meta["train"][k] for k in keys)
    if not (same_model and same_run and same_train):
        raise ckpt.CheckpointError(f"{out} holds a run with a different configuration; use "
                                   f"another --out")


def build_configs(config_name: str, env: str, overrides: dict[str, Any],
                  model_overrides: list[str] | None = None):
    """(ModelConfig, TrainConfig) of a preset with ``overrides`` (None values are ignored) and
    ``KEY=VALUE`` model overrides (:func:`~ha_perception.config.override_model`)."""
    model_cfg, train_defaults = named_config(config_name, env)
    if model_overrides:
        model_cfg = override_model(model_cfg, model_overrides)
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    extra = {k: v for k, v in overrides.items() if v is not None}
    unknown = set(extra) - fields
    if unknown:
        raise UsageError(f"unknown training options {sorted(unknown)}")
    return model_cfg, TrainConfig(**{**train_defaults, **extra})


def train(data: str | os.PathLike, out: str | os.PathLike, config_name: str = "cpu",
          env: str | None = None,
          overrides: dict[str, Any] | None = None, val: str | None = None, gen: str | None = None,
          progress: bool = True, command: str | None = None,
          model_config: ModelConfig | None = None,
          model_overrides: list[str] | None = None) -> Path:
    """Train (or resume) a dSLATE run in ``out``; returns the path of the exported ``model.pt``.

    ``model_config`` replaces the preset's model (the preset still gives the training defaults);
    ``model_overrides`` (``KEY=VALUE``) change single fields of it.
    """
    env = env or dataset_env(data)
    device = resolve_device(build_configs(config_name, env, overrides or {}, model_overrides)[
        1].device)
    rank, world, created = _distributed(device)
    try:
        path = _train(Path(data), Path(out), config_name, env, overrides, val, gen, progress,
                      command, model_config, rank, world, model_overrides, device)
        # every rank done before any tears gloo down (a rank leaving early aborted the other)
        if created:
            torch.distributed.barrier()
        return path
    finally:
        if created:
            torch.distributed.destroy_process_group()


def _train(data: Path, out: Path, config_name, env, overrides, val, gen, progress, command,
           model_config, rank: int, world: int, model_overrides: list[str] | None = None,
           device: torch.device | None = None) -> Path:
    train_set = load_videos(data)
    env = env or dataset_env(data)
    model_cfg, tc = build_configs(config_name, env, overrides or {}, model_overrides)
    if model_config is not None:
        model_cfg = override_model(model_config, model_overrides or [])
    from .trainer import set_object_mass, with_object_mass

    stored = _stored_model(out) if rank == 0 or world == 1 else None
    if isinstance(stored, SpatialSlotsConfig) and isinstance(model_cfg, SpatialSlotsConfig):
        # a resumed run keeps the object size it started with (a format-2 run had none)
        model_cfg = set_object_mass(model_cfg, stored.spatial.object_mass)
    else:
        model_cfg = with_object_mass(model_cfg, train_set, tc.seed)  # part of config.json
    torch.set_num_threads(tc.threads)
    sets = _eval_sets(data, val, gen, tc, env) if rank == 0 else {}
    sources = {"train": str(data), **{k: v.source for k, v in sets.items()}, "world_size": world}
    meta = _run_meta(config_name, env, model_cfg, tc, sources)
    meta["command"] = command or " ".join(sys.argv)
    failure = None
    if rank == 0:
        try:
            make_dir(out)
            _check_resume(out, meta)
            atomic_write_text(out / ckpt.CONFIG, _json(meta, out / ckpt.CONFIG))
        except (OSError, ValueError) as exc:
            failure = exc
    if _any_rank_failed(failure is not None, world, device):
        raise failure or RuntimeError("rank 0 could not prepare the run directory")
    from .trainer import Trainer

    trainer = Trainer(model_cfg, tc, train_set, sets, out, rank, world, progress, device)
    trainer.run()
    return out / ckpt.WEIGHTS


def _any_rank_failed(failed: bool, world: int, device: torch.device | None = None) -> bool:
    """Share rank 0's setup result so that no rank waits forever on a failed peer."""
    if world <= 1:
        return failed
    import torch.distributed as dist

    flag = torch.tensor([float(failed)], device=device)
    dist.broadcast(flag, 0)
    return bool(flag.item())


def _json(obj: Any, path: Path) -> str:
    return json_text(obj, path, indent=2) + "\n"  # non-finite numbers refused, never written

