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

Loading is bounded before anything is inflated: the zip archive's central directory (read with
:mod:`zipfile`, not torch) must declare no more bytes than a limit (:func:`load_model`: 10x the
parameter bytes the config implies, plus 1 MiB; otherwise :data:`MAX_CHECKPOINT_BYTES`) and hold
no compressed entry (``torch.save`` writes none; a compressed one is how a small file inflates to
gigabytes). Every entry's CRC-32 is then checked (torch's reader does not: flipped bytes would
load as weights). A refusal never forwards torch's advice to load unsafely.
"""
from __future__ import annotations

import contextlib
import io
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from ha_msgs_py.errors import HAError
from ha_msgs_py.files import atomic_write_bytes, read_versioned_json

from .config import FORMAT_VERSION, ConfigError, model_config_from_dict
from .core.config import ModelConfig

__all__ = ["FORMAT", "CheckpointError", "MAX_CHECKPOINT_BYTES", "byte_limit", "check_archive",
           "atomic_save", "read_config", "load_payload", "load_model", "upgrade_state",
           "resolve_weights", "weights_fingerprint"]

#: the model config typed by its ``kind``, every field present (older formats lack the fields
#: of config.ADDED_FIELDS and name the model by three flags, config.LEGACY_KINDS), and the slot
#: attention of spatial slots stored as its core's layers (format 4 and older: its own,
#: :func:`upgrade_state`)
FORMAT = f"ha-dslate/{FORMAT_VERSION}"
FORMATS = {f"ha-dslate/{n}": n for n in range(1, FORMAT_VERSION + 1)}
CONFIG = "config.json"
TRAINING_STATE = "checkpoint.pt"
WEIGHTS = "model.pt"


#: the most bytes a checkpoint may declare when no model config bounds it
MAX_CHECKPOINT_BYTES = 2 << 30
#: a config's bound: this many times its parameter bytes (a training checkpoint holds about 3x:
#: the weights and Adam's two moments), plus :data:`_HEADROOM` for the archive's own records
LIMIT_FACTOR = 10
_HEADROOM = 1 << 20


class CheckpointError(HAError, ValueError):
    """A checkpoint is missing, corrupt, or does not match its configuration."""


def byte_limit(model) -> int:
    """The most bytes a checkpoint of ``model`` (an ``nn.Module``) may declare."""
    state = model.state_dict().values()
    return LIMIT_FACTOR * sum(t.numel() * t.element_size() for t in state) + _HEADROOM


def check_archive(path: Path, max_bytes: int) -> None:
    """Refuse, from the zip central directory alone, an archive that would inflate past
    ``max_bytes`` or holds compressed entries (a file that is not a zip must itself be smaller);
    then read every entry and refuse one whose bytes fail the CRC-32 the archive stores for it
    (torch's own reader never checks them, so flipped bytes would load as weights)."""
    size = path.stat().st_size
    declared, packed, archive = size, [], None
    if zipfile.is_zipfile(path):
        try:
            archive = zipfile.ZipFile(path)
            infos = archive.infolist()
        except (zipfile.BadZipFile, OSError, ValueError) as exc:
            raise CheckpointError(f"checkpoint {path} is corrupt: {exc}") from None
        declared = max(size, sum(i.file_size for i in infos))
        packed = [i.filename for i in infos if i.compress_type != zipfile.ZIP_STORED]
    with archive or contextlib.nullcontext():
        if packed:
            raise CheckpointError(f"checkpoint {path} holds compressed entries ({packed[0]}, "
                                  f"...), which torch.save never writes; refused before "
                                  f"inflating it")
        if declared > max_bytes:
            raise CheckpointError(f"checkpoint {path} declares {declared} bytes, more than the "
                                  f"{max_bytes} allowed; refused before inflating it")
        if archive is not None:
            _check_crcs(path, archive)


def _check_crcs(path: Path, archive: zipfile.ZipFile) -> None:
    try:
        bad = archive.testzip()
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, NotImplementedError) as exc:
        raise CheckpointError(f"checkpoint {path} is corrupt: {exc}") from None
    if bad is not None:
        raise CheckpointError(f"checkpoint {path} is corrupt: the bytes of {bad} fail their "
                              f"CRC-32 check")


def atomic_save(obj: Any, path: str | os.PathLike) -> None:
    """torch.save to ``path`` through a temporary file and a rename.

    The archive is built in memory and written by plain Python I/O, so that a full disk is one
    ``OSError`` naming ``path`` (not torch's RuntimeError) and leaves only the previous file."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def read_config(directory: str | os.PathLike) -> dict[str, Any]:
    """The run's ``config.json`` as a dict; raises CheckpointError."""
    path = Path(directory) / CONFIG
    data = read_versioned_json(path, FORMATS, CheckpointError,
                               wrong_format=f"{path} is not a {FORMAT} config",
                               missing=f"no {CONFIG} next to the checkpoint in {Path(directory)}")
    if "model" not in data:
        raise CheckpointError(f"{path} has no 'model' section")
    return data


def load_payload(path: str | os.PathLike, max_bytes: int = MAX_CHECKPOINT_BYTES) -> dict[str, Any]:
    """torch.load with weights_only=True once :func:`check_archive` passed; any failure becomes a
    CheckpointError (one line, without torch's advice to load unsafely)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} "
                              f"{'is not a file' if path.exists() else 'does not exist'}")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty")
    check_archive(path, max_bytes)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise CheckpointError(f"checkpoint {path} is not a tensor file: it holds objects other "
                              f"than tensors, which HA never loads") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        text = text.split(". ")[0]  # miniz's advice about how files get corrupted, left out
        if "weights_only" in text or "trust" in text:
            text = "it holds objects other than tensors, which HA never loads"
        raise CheckpointError(
            f"checkpoint {path} is corrupt or not a tensor file: {text}") from None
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


def upgrade_state(state: dict[str, Any], model) -> dict[str, Any]:
    """``state`` (a state dict for ``model``) in today's layout, its tensors untouched.

    Spatial slots compose their slot attention around the SlotAttention core since format 5, so
    the core's layers moved from ``slot_attention.<layer>`` to ``slot_attention.core.<layer>``;
    a state dict of format 4 or older (the shipped checkpoints, a run dir to resume) gets them
    renamed. Any other state dict is returned as it is.
    """
    old, new = "slot_attention.", "slot_attention.core."
    # the core's layers, as the model names them (none: a model without the core, SLATE)
    core = {key[len(new):].split(".")[0] for key in model.state_dict() if key.startswith(new)}
    if not core or f"{old}mu" not in state:
        return state
    return {(new + key[len(old):] if key.startswith(old)
             and key[len(old):].split(".")[0] in core else key): value
            for key, value in state.items()}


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
    model = build_model(cfg)
    payload = load_payload(weights, byte_limit(model))
    state = upgrade_state(payload.get("model", payload), model)
    try:
        model.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError, AttributeError) as exc:
        first = str(exc).strip().splitlines()[0:2]
        raise CheckpointError(f"{weights} does not match its config: {' '.join(first)}") from None
    model.eval()
    return model, meta
