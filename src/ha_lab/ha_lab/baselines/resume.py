"""Resuming a killed BC / IQL training run (:func:`.offline_rl.train`) where it stopped, so that
it ends byte for byte where a run that never stopped ends.

Every checkpoint of a run that has not finished also writes ``resume.pt``, one tensor file:

    format      :data:`FORMAT`
    step        the gradient steps done
    config      the run's :class:`~.offline_rl.OfflineRLConfig` (JSON text)
    modules     every module and optimiser of the algorithm (what d3rlpy's ``save_model``
                writes: the networks, the IQL target critics, Adam's moments)
    generators  every generator the run draws from: numpy's global one (d3rlpy's buffer draws
                its indices from it), the hindsight goal picker's ``Generator``
                (:class:`~.relabel.HindsightGoalPicker`), torch's CPU generator and Python's
                ``random`` (``d3rlpy.seed`` seeds all three globals)
    running     the loss sums since the last log row (JSON text), so that the next row is the
                mean over the same steps

A rerun of the same command into the same directory finds it and goes on from its step: the
same batches, goals and weights as the unbroken run. A finished run removes it. It is read
as a checkpoint is (``ha_perception.checkpoint.load_payload``): bounded by the algorithm's size
before anything is inflated, every zip entry's CRC-32 verified (flipped bytes are refused, not
resumed from), ``torch.load(weights_only=True)``; anything that is not a resume state of this
run's algorithm is a :class:`ResumeError` in one line naming the file, and nothing is resumed.
"""
from __future__ import annotations

import json
import random
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ha_msgs_py.errors import HAError

__all__ = ["FILE", "FORMAT", "ResumeError", "byte_bound", "clear", "generator_state", "modules",
           "restore", "save", "set_generator_state"]

FILE = "resume.pt"
FORMAT = "ha-baseline-resume/1"
#: what an older HA wrote beside a d3rlpy ``save_model`` file; removed with it
STALE = ("resume-rng.npz",)


class ResumeError(HAError, ValueError):
    """A resume file is damaged, or is not a resume state of this run's algorithm."""


def modules(algo) -> dict:
    """Every module and optimiser of a built d3rlpy algorithm, by name (its checkpointer's)."""
    return algo.impl.modules.create_checkpointer("cpu:0").modules


def generator_state(picker) -> dict:
    """Every generator's state (module doc): torch's as a tensor, the others as JSON text."""
    import torch

    _, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, py_gauss = random.getstate()
    return {"numpy": json.dumps({"keys": keys.tolist(), "pos": int(pos),
                                 "has_gauss": int(has_gauss), "gauss": float(gauss)}),
            "picker": json.dumps(picker.state),
            "python": json.dumps([version, list(internal), py_gauss]),
            "torch": torch.get_rng_state()}


def set_generator_state(state: dict, picker) -> None:
    """Restore what :func:`generator_state` returned; a ValueError / TypeError / KeyError when
    it is not one."""
    import torch

    np_state = json.loads(state["numpy"])
    keys = np.asarray(np_state["keys"], dtype=np.int64)
    if keys.shape != (624,) or keys.min() < 0 or keys.max() >= 2**32:
        raise ValueError("numpy's state is not 624 32-bit words")
    version, internal, py_gauss = json.loads(state["python"])
    rng = state["torch"]
    if not isinstance(rng, torch.Tensor) or rng.dtype != torch.uint8:
        raise TypeError("torch's state is not a byte tensor")
    np.random.set_state(("MT19937", keys.astype(np.uint32), int(np_state["pos"]),
                         int(np_state["has_gauss"]), float(np_state["gauss"])))
    random.setstate((int(version), tuple(int(v) for v in internal), py_gauss))
    torch.set_rng_state(rng.clone())
    picker.state = json.loads(state["picker"])


def save(algo, cfg, step: int, picker, out: Path, running: dict | None = None) -> None:
    """Write the algorithm's full state after ``step`` steps, every generator's and the
    ``running`` sums (a JSON-able dict) into ``out/resume.pt`` (atomically; a full disk is one
    OSError naming it)."""
    from ha_perception.checkpoint import atomic_save

    state = {"format": FORMAT, "step": int(step), "config": _config_text(cfg),
             "modules": {name: m.state_dict() for name, m in modules(algo).items()},
             "generators": generator_state(picker), "running": json.dumps(running or {})}
    atomic_save(state, Path(out) / FILE)


def restore(algo, cfg, picker, out: Path, steps: int) -> tuple[int, dict]:
    """(the step to go on from, the running sums saved with it): the step ``out/resume.pt`` was
    written at, its state loaded into ``algo``, the generators and ``picker``, when it holds an
    unfinished run of the same config that is short of ``steps``; else (0, {}): a fresh start.
    Raises :class:`ResumeError` for a file that is damaged or not a resume state of ``algo``."""
    path = Path(out) / FILE
    if not path.exists():
        return 0, {}
    payload = _read(path, algo)
    try:
        done = payload["step"]
        same = payload["config"] == _config_text(cfg)
        if not isinstance(done, int) or not isinstance(payload["config"], str):
            raise TypeError("its step or config has the wrong type")
    except (KeyError, TypeError) as exc:
        raise ResumeError(f"{path} is not a resume state: {_first_line(exc)}; delete it to "
                          f"start the run afresh") from None
    if not same or not 0 < done < steps:
        return 0, {}
    try:
        running = json.loads(payload["running"])
        sums, count = running.get("sums", {}), running.get("count", 0)
        if not (isinstance(sums, dict) and isinstance(count, int)
                and all(isinstance(v, float) for v in sums.values())):
            raise TypeError("its running loss sums are not {name: float} and a count")
        _load_modules(algo, payload["modules"])
        set_generator_state(payload["generators"], picker)
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
        raise ResumeError(f"{path} does not hold a resume state of this run's {cfg.method}: "
                          f"{_first_line(exc)}; delete it to start the run afresh") from None
    algo.set_grad_step(done)
    return done, running


def clear(out: Path) -> None:
    """Remove the resume file of a finished run (and an older HA's second file)."""
    for name in (FILE, *STALE):
        (Path(out) / name).unlink(missing_ok=True)


def _config_text(cfg) -> str:
    return json.dumps(asdict(cfg), sort_keys=True)


def _first_line(exc: BaseException) -> str:
    """``exc`` on one line: its first two (torch's "Error(s) in loading ..." says what on its
    second)."""
    lines = [ln.strip() for ln in str(exc).strip().splitlines()[:2]]
    return " ".join(lines) if lines else type(exc).__name__


def byte_bound(algo) -> int:
    """The most bytes a file of ``algo``'s whole state may declare: 10x the parameter bytes of
    its modules, plus headroom (the weights and Adam's two moments are about 3x)."""
    import torch

    from ha_perception.checkpoint import byte_limit

    return byte_limit(torch.nn.ModuleList([m for m in modules(algo).values()
                                           if isinstance(m, torch.nn.Module)]))


def _read(path: Path, algo) -> dict:
    """The payload of ``path``, bounded by :func:`byte_bound` before anything is inflated."""
    from ha_perception.checkpoint import CheckpointError, load_payload

    try:
        payload = load_payload(path, byte_bound(algo))
    except CheckpointError as exc:
        raise ResumeError(f"resume file {str(exc).removeprefix('checkpoint ')}; delete it to "
                          f"start the run afresh") from None
    if payload.get("format") != FORMAT:
        raise ResumeError(f"{path} is not a resume state of format {FORMAT} (an older HA's, or "
                          f"another file); delete it to start the run afresh")
    return payload


def _load_modules(algo, states: dict) -> None:
    """Load every module and optimiser strictly: each one present, with its own shapes."""
    import torch

    for name, target in modules(algo).items():
        state = states.get(name) if isinstance(states, dict) else None
        if not isinstance(state, dict):
            raise ValueError(f"it holds no state dict of {name!r}")
        if isinstance(target, torch.nn.Module):
            target.load_state_dict(state, strict=True)
            continue
        if "optim" not in state:  # d3rlpy's wrapper would skip it with a warning
            raise ValueError(f"{name!r} holds no optimiser state")
        target.load_state_dict(state)
        _check_moments(name, target.optim)


def _check_moments(name: str, optim) -> None:
    """Adam's moments have their parameter's shape (torch checks only the group sizes)."""
    for group in optim.param_groups:
        for p in group["params"]:
            for key, value in optim.state.get(p, {}).items():
                if getattr(value, "ndim", 0) and value.shape != p.shape:
                    raise ValueError(f"{name}: {key} has shape {tuple(value.shape)}, its "
                                     f"parameter {tuple(p.shape)}")
