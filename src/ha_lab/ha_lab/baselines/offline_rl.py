"""Pixel goal-conditioned BC and IQL baselines on d3rlpy 2.8.1 (paper App. C, "BC" and "IQL").

* **BC**: a deterministic policy π(o_t, o_g) regressed onto the dataset's actions with an MSE
  loss (App. C, "We use an MSE loss").
* **IQL**: expectile value regression L_V (Eq. 1), the TD loss L_Q with V(s') as the backup
  (Eq. 2) and advantage-weighted extraction L_π (Eq. 3), as d3rlpy's ``IQL``.

Both see the goal-stacked image uint8 [6, H, W] (``relabel.goal_stack``) scaled to [0, 1]
(``PixelObservationScaler``) through d3rlpy's Nature-DQN pixel encoder, and predict actions
scaled into [-1, 1] with the env's action-space bounds (``MinMaxActionScaler``), so the
tanh-squashed outputs cover exactly the action box. Goals come from hindsight relabelling
(:mod:`.relabel`).

Checkpoints (a directory) never pickle:
    config.json   format, method, :class:`OfflineRLConfig`, shapes, action bounds, training record
    policy.pt     the policy network's ``state_dict`` only (what evaluation needs; small)
    model.pt      optional: every module and optimiser (as ``algo.save_model`` writes them)
    resume.pt     while a run is unfinished: where a rerun goes on (:mod:`.resume`)
    log.csv       the mean losses every ``log_every`` steps (a resumed run keeps its rows)
The ``.pt`` files are read as dSLATE checkpoints are (``ha_perception.checkpoint.load_payload``:
bounded, CRC-checked, ``torch.load(weights_only=True)``); the algorithm is rebuilt from
config.json with ``create_impl((6, H, W), action_size)`` before the weights are loaded.
"""
from __future__ import annotations

import csv
import io
import json
import os
import time
from dataclasses import asdict, dataclass, fields
from math import inf
from pathlib import Path

import numpy as np

from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import check_fields, described
from ha_msgs_py.files import append_text, atomic_write_text, make_dir, write_json

from ..shipped import default_baseline_dir
from . import resume
from .relabel import goal_stack, to_replay_buffer

__all__ = ["FORMAT", "OfflineRLAgent", "OfflineRLConfig", "build_algo", "load_agent",
           "save_checkpoint", "train"]

FORMAT = "ha-baseline-offline-rl/1"
METHODS = ("bc", "iql")


@dataclass(frozen=True)
class OfflineRLConfig:
    """Hyperparameters of the pixel BC / IQL baselines; each field but ``method`` is a flag of
    ``ha baseline train`` (``ha_msgs_py.fields``).

    The IQL defaults are the sparse-reward, goal-reaching ones of the IQL paper (AntMaze:
    expectile 0.9, inverse temperature β = 10), since relabelled goals give a 0/1 reward.
    """

    method: str = described("bc", "the baseline", choices=METHODS)
    batch_size: int = described(64, "transitions per gradient step", range=(1, inf))
    learning_rate: float = described(3e-4, "Adam lr (BC; IQL actor and critics), > 0",
                                     range=(0.0, inf), aliases=("--lr",))
    feature_size: int = described(512, "width of the pixel encoder's last layer",
                                  range=(1, inf))
    gamma: float = described(0.99, "discount (IQL, Eq. 2), in (0, 1]", range=(0.0, 1.0))
    expectile: float = described(0.9, "IQL τ of L_2^τ (Eq. 1), in (0, 1)", range=(0.0, 1.0))
    weight_temp: float = described(10.0, "IQL β (Eq. 3), >= 0 (0: every action weighs the same)",
                                   range=(0.0, inf))
    max_weight: float = described(100.0, "clip of exp(β A) (IQL), > 0", range=(0.0, inf))
    tau: float = described(0.005, "target critic Polyak rate (IQL)", range=(0.0, 1.0))
    n_critics: int = described(2, "critic ensemble, min over it (IQL)", range=(1, inf))
    seed: int = described(0, "torch, numpy and goal-relabelling seed", range=(0, 2**32 - 1))

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise UsageError(f"method must be one of {METHODS}, got {self.method!r}")
        # the rules with an open end (a declared range is closed), then the declared ones
        if (self.batch_size < 1 or self.learning_rate <= 0 or self.feature_size < 1
                or self.max_weight <= 0):
            raise UsageError("batch_size, learning_rate, feature_size and max_weight must be "
                             "positive")
        if not 0.0 < self.expectile < 1.0 or not 0.0 < self.gamma <= 1.0:
            raise UsageError("expectile must be in (0, 1) and gamma in (0, 1]")
        check_fields(self)


def build_algo(cfg: OfflineRLConfig, action_low: np.ndarray, action_high: np.ndarray):
    """The d3rlpy algorithm (without its networks; call ``create_impl`` next)."""
    import d3rlpy

    common = {
        "batch_size": cfg.batch_size,
        "observation_scaler": d3rlpy.preprocessing.PixelObservationScaler(),
        "action_scaler": d3rlpy.preprocessing.MinMaxActionScaler(
            minimum=np.asarray(action_low, np.float32),
            maximum=np.asarray(action_high, np.float32)),
    }
    encoder = d3rlpy.models.PixelEncoderFactory(feature_size=cfg.feature_size)
    if cfg.method == "bc":
        algo_cfg = d3rlpy.algos.BCConfig(learning_rate=cfg.learning_rate,
                                         policy_type="deterministic",
                                         encoder_factory=encoder, **common)
    else:
        algo_cfg = d3rlpy.algos.IQLConfig(
            actor_learning_rate=cfg.learning_rate, critic_learning_rate=cfg.learning_rate,
            actor_encoder_factory=encoder, critic_encoder_factory=encoder,
            value_encoder_factory=encoder,
            gamma=cfg.gamma, tau=cfg.tau, n_critics=cfg.n_critics, expectile=cfg.expectile,
            weight_temp=cfg.weight_temp, max_weight=cfg.max_weight, **common)
    return algo_cfg.create(device="cpu:0")


def _policy_module(algo):
    modules = algo.impl.modules
    return modules.imitator if hasattr(modules, "imitator") else modules.policy


def save_checkpoint(algo, cfg: OfflineRLConfig, out: str | os.PathLike, action_low, action_high,
                    record: dict, full: bool = False) -> Path:
    """Write config.json and policy.pt (and model.pt when ``full``) into ``out``."""
    from ha_perception.checkpoint import atomic_save

    out = make_dir(out)
    meta = {"format": FORMAT, "method": cfg.method, "config": asdict(cfg),
            "observation_shape": list(algo.impl.observation_shape),
            "action_size": int(algo.impl.action_size),
            "action_low": np.asarray(action_low, float).tolist(),
            "action_high": np.asarray(action_high, float).tolist(), "train": record}
    # built in memory, written by plain Python I/O: a full disk is one OSError naming the file
    atomic_save(_policy_module(algo).state_dict(), out / "policy.pt")
    if full:  # what d3rlpy's save_model writes
        atomic_save({k: m.state_dict() for k, m in resume.modules(algo).items()}, out / "model.pt")
    write_json(out / "config.json", meta)  # non-finite numbers refused, never written
    return out


def train(cfg: OfflineRLConfig, images: np.ndarray, actions: np.ndarray, action_low, action_high,
          steps: int, out: str | os.PathLike, log_every: int = 250, save_every: int = 2000,
          full: bool = False, record: dict | None = None, progress: bool = True):
    """Train BC or IQL for ``steps`` gradient steps on relabelled videos; checkpoint into ``out``.

    A killed run, rerun into the same ``out``, goes on from its last checkpoint and ends with
    the weights of a run that never stopped, byte for byte (:mod:`.resume`).

    Args:
        images: [E, T, H, W, 3] uint8 videos; actions: [E, T-1, 6] float32.
        record: extra facts (dataset, command) stored under config.json's ``train``.
    Returns:
        The trained d3rlpy algorithm. ``out/log.csv`` holds the mean losses every ``log_every``.
    """
    import random

    import torch
    from tqdm import tqdm

    if steps < 1 or log_every < 1 or save_every < 1:
        raise UsageError(f"steps, log_every and save_every must be >= 1, got {steps}, "
                         f"{log_every} and {save_every}")
    _check_image_size(images.shape[2:4])
    random.seed(cfg.seed)  # every generator the run draws from, as d3rlpy.seed seeds them
    np.random.seed(cfg.seed)  # d3rlpy's buffer draws its indices from the global generator
    torch.manual_seed(cfg.seed)
    buffer = to_replay_buffer(images, actions, seed=cfg.seed)
    algo = build_algo(cfg, action_low, action_high)
    algo.create_impl((6, *images.shape[2:4]), int(actions.shape[-1]))
    out = make_dir(out)
    rec = dict(record or {}, videos=int(images.shape[0]), frames=int(images.shape[1]), steps=0)
    # a killed run goes on where it stopped
    done, running = resume.restore(algo, cfg, buffer.transition_picker, out, steps)
    before = _train_record(out) if done else {}
    if done:
        print(f"resuming {out} at step {done} of {steps}")
        rec["resumed_at"] = sorted({*before.get("resumed_at", []), done})
    # wall-clock seconds count on from the stopped run's
    start = time.perf_counter() - float(before.get("wall_s", 0.0))
    log = out / "log.csv"
    header = _kept_log(log, done)  # the stopped run's rows up to its checkpoint
    sums, count = dict(running.get("sums", {})), int(running.get("count", 0))
    for step in tqdm(range(done + 1, steps + 1), desc=f"train {cfg.method}",
                     disable=not progress, mininterval=5.0, initial=done, total=steps):
        for k, v in algo.update(buffer.sample_transition_batch(cfg.batch_size)).items():
            sums[k] = sums.get(k, 0.0) + float(v)
        count += 1
        if step % log_every == 0 or step == steps:
            rows = [] if header else [["step", "wall_s", *sorted(sums)]]
            header = header or sorted(sums)
            rows.append([step, round(time.perf_counter() - start, 1),
                         *(f"{sums[k] / count:.6g}" for k in header)])
            append_text(log, _csv_text(rows))
            sums, count = {}, 0
        if step % save_every == 0 or step == steps:
            rec.update(steps=step, wall_s=round(time.perf_counter() - start, 1))
            if step < steps:
                resume.save(algo, cfg, step, buffer.transition_picker, out,
                            {"sums": sums, "count": count})
            save_checkpoint(algo, cfg, out, action_low, action_high, rec,
                            full=full and step == steps)
    resume.clear(out)
    return algo


#: the smallest image side the Nature-DQN pixel encoder takes (its 8/4, 4/2, 3/1 convolutions)
MIN_IMAGE_SIDE = 36


def _check_image_size(hw) -> None:
    if min(hw) < MIN_IMAGE_SIDE:
        raise UsageError(f"the pixel encoder of BC / IQL needs images of at least "
                         f"{MIN_IMAGE_SIDE} x {MIN_IMAGE_SIDE}, got {hw[0]} x {hw[1]}; generate "
                         f"the dataset with a larger --image-size")


def _train_record(out: Path) -> dict:
    """The stopped run's training record (config.json's ``train``; empty if unreadable: the
    resume state itself holds all that the weights need)."""
    try:
        record = json.loads((out / "config.json").read_text())["train"]
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    return record if isinstance(record, dict) else {}


def _kept_log(path: Path, done: int) -> list[str] | None:
    """Rewrite ``path`` with its header and the rows up to step ``done`` (those after it came
    from weights the stopped run never checkpointed); returns the loss columns of its header
    (None: no header yet, the next row writes it). A fresh run (``done`` 0) starts it empty."""
    lines = []
    if done and path.exists():
        lines = path.read_text().splitlines()
    header = lines[0].split(",") if lines and lines[0].startswith("step,wall_s") else None
    rows = [ln for ln in lines[1:] if header and ln.split(",")[0].isdigit()
            and int(ln.split(",")[0]) <= done]
    atomic_write_text(path, "".join(f"{ln}\n" for ln in ([lines[0], *rows] if header else [])))
    return header[2:] if header else None


def _csv_text(rows: list[list]) -> str:
    text = io.StringIO()
    csv.writer(text, lineterminator="\n").writerows(rows)
    return text.getvalue()


class OfflineRLAgent:
    """A trained BC / IQL policy acting on ``obs = {"image", "goal"}`` (the env contract)."""

    def __init__(self, algo, method: str, action_low, action_high) -> None:
        self.algo, self.name = algo, method
        self.low = np.asarray(action_low, np.float32)
        self.high = np.asarray(action_high, np.float32)
        self.observation_shape = tuple(algo.impl.observation_shape)

    def reset(self, obs: dict, info: dict | None = None) -> None:
        """Nothing to reset: the policy is memoryless."""

    def act(self, obs: dict, info: dict | None = None) -> np.ndarray:
        """π(o_t, o_g) -> action float32[6], clipped into the action box."""
        x = goal_stack(obs["image"], obs["goal"])
        if x.shape != self.observation_shape:
            raise UsageError(f"{self.name} was trained on inputs {self.observation_shape}, got "
                             f"{x.shape}")
        action = self.algo.predict(x[None])[0]
        return np.clip(action, self.low, self.high).astype(np.float32)


def load_agent(path: str | os.PathLike) -> OfflineRLAgent:
    """Rebuild a checkpoint directory written by :func:`save_checkpoint` (no pickle)."""
    path = Path(path)
    try:
        meta = json.loads((path / "config.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise OSError(f"{path} is not a BC/IQL checkpoint: {exc}") from None
    if meta.get("format") != FORMAT:
        raise UsageError(f"{path}/config.json has format {meta.get('format')!r}, expected "
                         f"{FORMAT!r}")
    known = {f.name for f in fields(OfflineRLConfig)}
    cfg = OfflineRLConfig(**{k: v for k, v in meta["config"].items() if k in known})
    algo = build_algo(cfg, meta["action_low"], meta["action_high"])
    algo.create_impl(tuple(meta["observation_shape"]), int(meta["action_size"]))
    from ha_perception.checkpoint import CheckpointError, byte_limit, load_payload

    policy = _policy_module(algo)  # bounded by its size before inflating (weights_only)
    if (path / "policy.pt").exists():
        file, state = path / "policy.pt", load_payload(path / "policy.pt", byte_limit(policy))
    elif (path / "model.pt").exists():
        file, state = path / "model.pt", load_payload(path / "model.pt", resume.byte_bound(algo))
        name = next((k for k, m in resume.modules(algo).items() if m is policy), None)
        state = state.get(name)
    else:
        raise OSError(f"{path} has neither policy.pt nor model.pt")
    try:
        policy.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise CheckpointError(f"{file} does not match {path / 'config.json'}: "
                              f"{str(exc).strip().splitlines()[0]}") from None
    return OfflineRLAgent(algo, cfg.method, meta["action_low"], meta["action_high"])


# ---- the harness's method protocol (ha_lab.eval.methods) ----------------------------------------
class OfflineRLMethod:
    """``bc`` / ``iql`` for :mod:`ha_lab.eval.harness`: the policy is loaded once per process.

    ``spec.checkpoint`` is the BC/IQL checkpoint directory (default: the shipped one);
    ``spec.options["threads"]`` the torch threads per process (default 1). Pixels only: the
    policy never reads ``info``.
    """

    def __init__(self, spec, method: str) -> None:
        import torch

        torch.set_num_threads(int(spec.options.get("threads", 1)))
        path = Path(spec.checkpoint) if spec.checkpoint else default_baseline_dir(spec.env, method)
        if not (path / "config.json").exists():
            raise UsageError(f"no {method} checkpoint at {path}; train one with `ha baseline "
                             f"train --method "
                             f"{method} --env {spec.env} --data DIR --out {path} --steps N`")
        self.agent = load_agent(path)
        if self.agent.name != method:
            raise UsageError(f"{path} holds a {self.agent.name} checkpoint, not {method}")
        self.path = path

    def make_agent(self, env, seed: int) -> OfflineRLAgent:
        low, high = env.action_space.low, env.action_space.high
        if not (np.allclose(low, self.agent.low) and np.allclose(high, self.agent.high)):
            raise UsageError(f"{self.path} was trained for the action box "
                             f"{self.agent.low}..{self.agent.high}, "
                             f"the env has {low}..{high}")
        return self.agent  # memoryless and deterministic: one agent serves every episode


def build_bc(spec) -> OfflineRLMethod:
    """``bc``: pixel goal-conditioned behaviour cloning (App. C); default checkpoint
    ``data/baselines/<env>/bc/``."""
    return OfflineRLMethod(spec, "bc")


def build_iql(spec) -> OfflineRLMethod:
    """``iql``: pixel goal-conditioned implicit Q-learning (App. C Eq. 1-3); default
    ``data/baselines/<env>/iql/``."""
    return OfflineRLMethod(spec, "iql")
