"""dSLATE checkpoints: tensors only (``torch.load(weights_only=True)``) plus a JSON config.

A run directory (``ha train --out RUN_DIR``) holds::

    config.json      {"format", "config_name", "env", "model": ModelConfig,
                      "train": TrainConfig, ...}
    checkpoint.pt    {"model": state dict, "optimizer": state dict, "step": int, "elapsed": float}
    model.pt         the model state dict alone (the file shipped with the package)
    metrics.csv      held-out metrics as training goes
    train.log        one line per evaluation

Every file is written to a temporary name and renamed into place, so a run killed at any moment
leaves the previous complete checkpoint behind.
"""
from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from ha_msgs_py.errors import HAError
from ha_msgs_py.files import atomic_write, read_versioned_json

from .config import ConfigError, ModelConfig, model_config_from_dict

__all__ = ["FORMAT", "CheckpointError", "atomic_save", "read_config", "load_payload", "load_model",
           "resolve_weights", "weights_fingerprint"]

#: every config field present; older formats lack the fields of config.ADDED_FIELDS
FORMAT = "ha-dslate/3"
FORMATS = {"ha-dslate/1": 1, "ha-dslate/2": 2, FORMAT: 3}
CONFIG = "config.json"
TRAINING_STATE = "checkpoint.pt"
WEIGHTS = "model.pt"


class CheckpointError(HAError, ValueError):
    """A checkpoint is missing, corrupt, or does not match its configuration."""


def atomic_save(obj: Any, path: str | os.PathLike) -> None:
    """torch.save to ``path`` through a temporary file and a rename."""
    atomic_write(path, lambda tmp: torch.save(obj, tmp))


def read_config(directory: str | os.PathLike) -> dict[str, Any]:
    """The run's ``config.json`` as a dict; raises CheckpointError."""
    path = Path(directory) / CONFIG
    data = read_versioned_json(path, FORMATS, CheckpointError,
                               wrong_format=f"{path} is not a {FORMAT} config",
                               missing=f"no {CONFIG} next to the checkpoint in {Path(directory)}")
    if "model" not in data:
        raise CheckpointError(f"{path} has no 'model' section")
    return data


def load_payload(path: str | os.PathLike) -> dict[str, Any]:
    """torch.load with weights_only=True; any failure becomes a CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError,
            ValueError) as exc:
        raise CheckpointError(
            f"checkpoint {path} is corrupt or not a tensor file: {exc}") from None
    if not isinstance(payload, dict):
        raise CheckpointError(f"checkpoint {path} does not hold a state dict")
    return payload


def resolve_weights(path: str | os.PathLike) -> Path:
    """A directory (run dir or shipped checkpoint dir) or a .pt file -> the weights file."""
    path = Path(path)
    if path.is_dir():
        for name in (WEIGHTS, TRAINING_STATE):
            if (path / name).is_file():
                return path / name
        raise CheckpointError(f"{path} holds neither {WEIGHTS} nor {TRAINING_STATE}")
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    return path


def weights_fingerprint(path: str | os.PathLike) -> str:
    """The first 12 hex digits of the SHA-256 of a checkpoint's weights file: names the weights
    wherever they were copied (a graph records it; the perception node announces it)."""
    import hashlib

    digest = hashlib.sha256()
    with open(resolve_weights(path), "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:12]


def load_model(path: str | os.PathLike):
    """(the model in eval mode, config dict) from a checkpoint directory or weights file.

    The model is the one its config describes (:func:`ha_perception.model.build_model`).
    """
    from .model import build_model

    weights = resolve_weights(path)
    meta = read_config(weights.parent)
    try:
        cfg: ModelConfig = model_config_from_dict(meta["model"], FORMATS[meta["format"]])
    except ConfigError as exc:
        raise CheckpointError(f"{weights.parent / CONFIG}: {exc}") from None
    payload = load_payload(weights)
    state = payload.get("model", payload)
    model = build_model(cfg)
    try:
        model.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError, AttributeError) as exc:
        first = str(exc).strip().splitlines()[0:2]
        raise CheckpointError(f"{weights} does not match its config: {' '.join(first)}") from None
    model.eval()
    return model, meta
