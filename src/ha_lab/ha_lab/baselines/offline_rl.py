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
    model.pt      optional: every module and optimiser (``algo.save_model``) to inspect
    resume.pt, resume-rng.npz   while a run is unfinished: where a rerun goes on (:mod:`.resume`)
Both ``.pt`` files are read with ``torch.load(weights_only=True)``; the algorithm is rebuilt from
config.json with ``create_impl((6, H, W), action_size)`` before the weights are loaded.
"""
from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import asdict, dataclass, fields
from math import inf
from pathlib import Path

import numpy as np

from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import check_fields, described
from ha_msgs_py.files import atomic_write, atomic_write_bytes, write_json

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
    weight_temp: float = described(10.0, "IQL β (Eq. 3)")
    max_weight: float = described(100.0, "clip of exp(β A) (IQL)")
    tau: float = described(0.005, "target critic Polyak rate (IQL)", range=(0.0, 1.0))
    n_critics: int = described(2, "critic ensemble, min over it (IQL)", range=(1, inf))
    seed: int = described(0, "torch, numpy and goal-relabelling seed", range=(0, 2**32 - 1))

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise UsageError(f"method must be one of {METHODS}, got {self.method!r}")
        # the rules with an open end (a declared range is closed), then the declared ones
        if self.batch_size < 1 or self.learning_rate <= 0 or self.feature_size < 1:
            raise UsageError("batch_size, learning_rate and feature_size must be positive")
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
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"format": FORMAT, "method": cfg.method, "config": asdict(cfg),
            "observation_shape": list(algo.impl.observation_shape),
            "action_size": int(algo.impl.action_size),
            "action_low": np.asarray(action_low, float).tolist(),
            "action_high": np.asarray(action_high, float).tolist(), "train": record}
    atomic_write_bytes(out / "policy.pt", _torch_bytes(_policy_module(algo).state_dict()))
    if full:
        atomic_write(out / "model.pt", lambda p: algo.save_model(str(p)))
    write_json(out / "config.json", meta)  # non-finite numbers refused, never written
    return out



def _torch_bytes(obj) -> bytes:
    """torch.save into memory: the file is then written by plain Python I/O (a full disk is one
    OSError naming it, not torch's RuntimeError)."""
    import io

    import torch

    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()

def train(cfg: OfflineRLConfig, images: np.ndarray, actions: np.ndarray, action_low, action_high,
          steps: int, out: str | os.PathLike, log_every: int = 250, save_every: int = 2000,
          full: bool = False, record: dict | None = None, progress: bool = True):
    """Train BC or IQL for ``steps`` gradient steps on relabelled videos; checkpoint into ``out``.

    Args:
        images: [E, T, H, W, 3] uint8 videos; actions: [E, T-1, 6] float32.
        record: extra facts (dataset, command) stored under config.json's ``train``.
    Returns:
        The trained d3rlpy algorithm. ``out/log.csv`` holds the mean losses every ``log_every``.
    """
    import torch
    from tqdm import tqdm

    if steps < 1:
        raise UsageError(f"steps must be >= 1, got {steps}")
    np.random.seed(cfg.seed)  # d3rlpy's buffer draws its indices from the global generator
    torch.manual_seed(cfg.seed)
    buffer = to_replay_buffer(images, actions, seed=cfg.seed)
    algo = build_algo(cfg, action_low, action_high)
    algo.create_impl((6, *images.shape[2:4]), int(actions.shape[-1]))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rec = dict(record or {}, videos=int(images.shape[0]), frames=int(images.shape[1]), steps=0)
    done = resume.restore(algo, cfg, out, steps)  # a killed run goes on where it stopped
    before = json.loads((out / "config.json").read_text())["train"] if done else {}
    if done:
        print(f"resuming {out} at step {done} of {steps}")
        rec["resumed_at"] = sorted({*before.get("resumed_at", []), done})
    # wall-clock seconds count on from the stopped run's
    start = time.perf_counter() - float(before.get("wall_s", 0.0))
    sums, count, header = {}, 0, None
    with open(out / "log.csv", "a" if done else "w", newline="") as log:
        writer = csv.writer(log)
        for step in tqdm(range(done + 1, steps + 1), desc=f"train {cfg.method}",
                         disable=not progress, mininterval=5.0, initial=done, total=steps):
            for k, v in algo.update(buffer.sample_transition_batch(cfg.batch_size)).items():
                sums[k] = sums.get(k, 0.0) + float(v)
            count += 1
            if step % log_every == 0 or step == steps:
                if header is None:
                    header = sorted(sums)
                    if not done:  # a resumed run appends to the log it already has
                        writer.writerow(["step", "wall_s", *header])
                writer.writerow([step, round(time.perf_counter() - start, 1),
                                 *(f"{sums[k] / count:.6g}" for k in header)])
                log.flush()
                sums, count = {}, 0
            if step % save_every == 0 or step == steps:
                rec.update(steps=step, wall_s=round(time.perf_counter() - start, 1))
                if step < steps:
                    resume.save(algo, out)  # before config.json names the step
                save_checkpoint(algo, cfg, out, action_low, action_high, rec,
                                full=full and step == steps)
    resume.clear(out)
    return algo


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
    if (path / "policy.pt").exists():
        from ha_perception.checkpoint import byte_limit, load_payload

        policy = _policy_module(algo)  # bounded by its size before inflating (weights_only)
        policy.load_state_dict(load_payload(path / "policy.pt", byte_limit(policy)))
    elif (path / "model.pt").exists():
        algo.load_model(str(path / "model.pt"))
    else:
        raise OSError(f"{path} has neither policy.pt nor model.pt")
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
