"""Resuming a killed BC / IQL training run (:func:`.offline_rl.train`) where it stopped.

Every checkpoint of a run that has not finished also writes ``resume.pt``: every module and
optimiser of the algorithm (d3rlpy's ``save_model``), and ``resume-rng.npz``: numpy's global
generator (d3rlpy draws its batches from it) and torch's. A rerun of the same command into the
same directory finds them with config.json's step count, and goes on from that step as if it had
never stopped (the same batches, the same weights). A finished run removes both files. They are
read with ``torch.load(weights_only=True)`` (inside d3rlpy's ``load_model``) and ``np.load``
without pickle.
"""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ha_msgs_py.files import atomic_write

__all__ = ["FILES", "clear", "restore", "save"]

FILES = ("resume.pt", "resume-rng.npz")


def save(algo, out: Path) -> None:
    """Write the algorithm's full state and both generators' into ``out``."""
    import torch

    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    atomic_write(out / "resume.pt", lambda p: algo.save_model(str(p)))
    arrays = {"kind": np.array(kind), "keys": keys, "pos": pos, "has_gauss": has_gauss,
              "gauss": gauss, "torch": torch.get_rng_state().numpy()}

    def write(path) -> None:
        with open(path, "wb") as f:  # a file object: np.savez adds no suffix to it
            np.savez(f, **arrays)

    atomic_write(out / "resume-rng.npz", write)


def restore(algo, cfg, out: Path, steps: int) -> int:
    """The step to go on from: the one ``out`` stopped at, its state loaded into ``algo`` and
    the generators, when ``out`` holds an unfinished run of the same config that is short of
    ``steps``; else 0 (a fresh start)."""
    import torch

    if not all((out / name).exists() for name in FILES):
        return 0
    try:
        meta = json.loads((out / "config.json").read_text())
        done = int(meta["train"]["steps"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0
    if meta.get("config") != json.loads(json.dumps(asdict(cfg))) or not 0 < done < steps:
        return 0
    algo.load_model(str(out / "resume.pt"))
    with np.load(out / "resume-rng.npz", allow_pickle=False) as rng:
        np.random.set_state((str(rng["kind"]), rng["keys"], int(rng["pos"]),
                             int(rng["has_gauss"]), float(rng["gauss"])))
        torch.set_rng_state(torch.from_numpy(rng["torch"].copy()))
    algo.set_grad_step(done)
    return done


def clear(out: Path) -> None:
    """Remove the resume files of a finished run."""
    for name in FILES:
        (out / name).unlink(missing_ok=True)
