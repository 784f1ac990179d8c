"""The training loop behind :func:`.train.train` (one process of a DDP job, or
alone)."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from ha_msgs_py.errors import OperationError, UsageError

from .. import checkpoint as ckpt
from ..api import Perception
from ..config import config_to_dict
from ..core.config import ModelConfig
from ..core.slot_filter import prepare_images
from ..device import autocast_dtype, resolve_device, to_cpu
from ..model import build_model
from ..slate.config import SlateConfig
from ..spatial.config import SpatialSlotsConfig
from ..spatial.model import SpatialSlots
from .config import TrainConfig, lr_factor
from .evaluate import evaluate
from .runlog import RunLog
from .videos import VideoSet

__all__ = ["Trainer", "BACKGROUND_FRAMES", "background_frames", "with_object_mass"]

#: training frames whose per-pixel median is the background of spatial slots
BACKGROUND_FRAMES = 1024


def background_frames(train_set: VideoSet, seed: int) -> torch.Tensor:
    """uint8 frames [F, H, W, 3] spread over the training set (F <= BACKGROUND_FRAMES)."""
    frames = train_set.arrays["images"]
    total = frames.shape[0] * frames.shape[1]
    pick = np.random.default_rng(seed).choice(total, min(BACKGROUND_FRAMES, total), replace=False)
    return torch.from_numpy(frames.reshape(-1, *frames.shape[2:])[np.sort(pick)])


def set_object_mass(cfg: ModelConfig, mass: float) -> ModelConfig:
    """``cfg`` with ``spatial.object_mass`` = ``mass`` (a SLATE config, which has none: itself)."""
    if not isinstance(cfg, SpatialSlotsConfig):
        return cfg
    return dataclasses.replace(cfg, spatial=dataclasses.replace(cfg.spatial, object_mass=mass))


def with_object_mass(cfg: ModelConfig, train_set: VideoSet, seed: int) -> ModelConfig:
    """``cfg`` with ``spatial.object_mass`` measured on the training frames (every object in
    view)."""
    from ..spatial.seeds import estimate_background, measure_object_mass

    if not isinstance(cfg, SpatialSlotsConfig) or cfg.spatial.object_mass > 0:
        return cfg
    x = prepare_images(background_frames(train_set, seed), cfg.image_size)
    mass = measure_object_mass(x, estimate_background(x), cfg.spatial.fg_threshold, cfg.patch,
                               train_set.num_objects)
    return set_object_mass(cfg, round(mass, 3))


class Trainer:
    """Adam over whole-video losses; resumable from ``out/checkpoint.pt``; rank 0 logs and
    saves."""

    def __init__(self, model_cfg: ModelConfig, tc: TrainConfig, train_set: VideoSet,
                 eval_sets: dict[str, VideoSet], out: Path, rank: int = 0, world: int = 1,
                 progress: bool = True, device: torch.device | None = None) -> None:
        self.tc, self.train_set, self.eval_sets = tc, train_set, eval_sets
        self.out, self.rank, self.world, self.progress = Path(out), rank, world, progress
        self.device = resolve_device(tc.device) if device is None else device
        self.autocast = autocast_dtype(tc.precision, self.device)
        torch.manual_seed(tc.seed)  # the same initial weights on every rank
        # initialised on the CPU, so on any device the same
        self.model = build_model(model_cfg).to(self.device)
        acts = train_set.arrays["actions"].reshape(-1, train_set.arrays["actions"].shape[-1])
        self.model.dynamics.set_action_stats(torch.from_numpy(acts.mean(0)).to(self.device),
                                             torch.from_numpy(acts.std(0)).to(self.device))
        if isinstance(self.model, SpatialSlots):
            # the empty scene: the median of frames spread over the training set
            self.model.set_background(background_frames(train_set, tc.seed))
        self.opt = torch.optim.Adam(self.model.param_groups(tc.lr))
        self.loss_weights = tc.loss_weights  # built once, passed whole to every step
        self.step, self.elapsed = 0, 0.0
        if tc.init and not (self.out / ckpt.TRAINING_STATE).exists():
            self._init_from(tc.init, model_cfg)
        self._resume()
        self.net = self.model
        if world > 1:
            from torch.nn.parallel import DistributedDataParallel

            # the dynamics is idle during the independent-image warm-up steps, so some
            # parameters get no gradient on those steps
            self.net = DistributedDataParallel(self.model, find_unused_parameters=True,
                                               device_ids=[self.device.index]
                                               if self.device.type == "cuda" else None)
        self.total_steps = tc.steps
        if tc.epochs is not None and tc.steps is None:
            self.total_steps = max(1, int(tc.epochs * len(train_set) / (tc.batch_size * world)))
        if self.total_steps is None and tc.minutes is None:
            raise UsageError("give a step budget (steps or epochs) or a time budget (minutes)")
        self.log = RunLog(self.out, self.step) if rank == 0 else None

    # ---- state ---------------------------------------------------------------------------
    def _init_from(self, path: str, model_cfg: ModelConfig) -> None:
        """Fine-tuning: the weights of another run (same model config), a fresh optimiser at
        step 0.

        The object size measured on the data may differ, and the background stays this run's
        (the median of the frames it trains on).
        """
        model, _ = ckpt.load_model(path)
        if config_to_dict(set_object_mass(model.cfg,
                                          0.0)) != config_to_dict(set_object_mass(model_cfg, 0.0)):
            raise ckpt.CheckpointError(f"--init {path} holds a model with a different "
                                       f"configuration")
        spatial = isinstance(self.model, SpatialSlots)
        background = self.model.background.clone() if spatial else None
        self.model.load_state_dict(model.state_dict())
        if background is not None:
            self.model.background.copy_(background)

    def _resume(self) -> None:
        path = self.out / ckpt.TRAINING_STATE
        if not path.exists():
            return
        payload = ckpt.load_payload(path, ckpt.byte_limit(self.model))
        try:
            self.model.load_state_dict(ckpt.upgrade_state(payload["model"], self.model))
            self.opt.load_state_dict(payload["optimizer"])
            self.step, self.elapsed = int(payload["step"]), float(payload["elapsed"])
        except (KeyError, RuntimeError, ValueError) as exc:
            raise ckpt.CheckpointError(f"{path} does not match this run's configuration: "
                                       f"{str(exc).splitlines()[0]}") from None

    def _save(self) -> None:
        if self.rank != 0:
            return
        bad = [n for n, t in self.model.state_dict().items()
               if t.is_floating_point() and not torch.isfinite(t).all()]
        if bad:
            raise OperationError(f"step {self.step}: non-finite weights {bad[:3]}; nothing "
                                 f"written, the last good "
                                 f"checkpoint in {self.out} is kept")
        weights = to_cpu(self.model.state_dict())  # checkpoints stay device-free
        state = {"model": weights, "optimizer": to_cpu(self.opt.state_dict()), "step": self.step,
                 "elapsed": self.elapsed}
        ckpt.atomic_save(state, self.out / ckpt.TRAINING_STATE)
        ckpt.atomic_save(weights, self.out / ckpt.WEIGHTS)

    # ---- schedule ------------------------------------------------------------------------
    def _progress(self) -> float:
        parts = [0.0]
        if self.total_steps:
            parts.append(self.step / self.total_steps)
        if self.tc.minutes:
            parts.append(self.elapsed / (60.0 * self.tc.minutes))
        return max(parts)

    def _done(self) -> bool:
        done = self._progress() >= 1.0
        if self.world > 1:  # rank 0's clock decides, so every rank stops at the same step
            import torch.distributed as dist

            flag = torch.tensor([float(done)], device=self.device)  # NCCL needs CUDA tensors
            dist.broadcast(flag, 0)
            done = bool(flag.item())
        return done

    def _set_lr(self) -> None:
        p = self._progress()
        for group in self.opt.param_groups:
            peak = self.tc.lr if group["name"] == "main" else self.model.cfg.dvae.lr
            group["lr"] = peak * lr_factor(self.tc, self.step, p, group["warmup"])

    # ---- one step ------------------------------------------------------------------------
    def _train_step(self) -> dict[str, float]:
        tc = self.tc
        rng = np.random.default_rng([tc.seed, self.step, self.rank])
        batch = self.train_set.batch(rng.integers(0, len(self.train_set), tc.batch_size))
        torch.manual_seed(tc.seed * 1_000_003 + self.step * self.world + self.rank)
        self._set_lr()
        images, actions = (self._to_device(batch[k]) for k in ("images", "actions"))
        with torch.autocast(self.device.type, dtype=self.autocast or torch.float32,
                            enabled=self.autocast is not None):
            losses = self.net(images, actions, self.step, weights=self.loss_weights,
                              independent=self.step < tc.independent_steps)
        bad = [k for k, v in losses.items() if not torch.isfinite(v.detach()).all()]
        if bad:
            raise OperationError(f"step {self.step}: non-finite loss {', '.join(bad)}; training "
                                 f"stopped, the "
                                 f"last good checkpoint in {self.out} is kept")
        self.opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), tc.grad_clip,
                                       norm_type=float("inf"))
        self.opt.step()
        self.step += 1
        return {k: float(v.detach()) for k, v in losses.items()}

    def _to_device(self, array: np.ndarray) -> torch.Tensor:
        """A batch array on the training device; through pinned memory to a GPU, without
        waiting."""
        t = torch.from_numpy(array)
        if self.device.type == "cuda":
            return t.pin_memory().to(self.device, non_blocking=True)
        return t

    def _evaluate(self, running: dict[str, list[float]]) -> dict:
        t0 = time.time()
        row = {"step": self.step, "minutes": self.elapsed / 60.0,
               "images": self.step * self.tc.batch_size * self.world
               * self.train_set.arrays["images"].shape[1], "lr": self.opt.param_groups[0]["lr"],
               "tau": (self.model.cfg.dvae.tau(self.step)
                       if isinstance(self.model.cfg, SlateConfig) else None)}
        row.update({f"loss_{k}": float(np.mean(v)) for k, v in running.items() if v})
        # scored as control encodes: through Perception.encode, in eval mode
        perception = Perception(self.model, device=str(self.device))
        try:
            for prefix, key in (("", "val"), ("gen_", "gen")):
                if key in self.eval_sets:
                    metrics = evaluate(perception, self.eval_sets[key], seed=self.tc.seed)
                    row.update({prefix + k: v for k, v in metrics.items()})
        finally:
            self.model.train()
        row["eval_seconds"] = time.time() - t0
        self.log.append(row)
        return row

    # ---- loop ----------------------------------------------------------------------------
    def run(self) -> None:
        from tqdm import tqdm

        bar = tqdm(total=self.total_steps, initial=self.step, unit="step", desc="train dSLATE",
                   disable=not self.progress or self.rank != 0, dynamic_ncols=True)
        running: dict[str, list[float]] = {}
        if self.rank == 0 and self.step == 0:
            self._evaluate(running)
        last_save, session_start, base = time.time(), time.time(), self.elapsed
        while not self._done():
            for k, v in self._train_step().items():
                running.setdefault(k, []).append(v)
            self.elapsed = base + time.time() - session_start
            bar.update(1)
            if self.rank == 0 and self.step % self.tc.eval_interval == 0:
                row = self._evaluate(running)
                running = {}
                bar.set_postfix({k: f"{row[k]:.3g}" for k in ("loss_total", "fg_ari", "isolate")
                                 if row.get(k) is not None}, refresh=False)
            elif self.step % 20 == 0 and running.get("total"):
                bar.set_postfix(loss=f"{np.mean(running['total'][-20:]):.4g}", refresh=False)
            if time.time() - last_save >= 60.0 * self.tc.checkpoint_minutes:
                self._save()
                last_save = time.time()
        if self.rank == 0 and self.step % self.tc.eval_interval != 0:
            self._evaluate(running)
        self._save()
        bar.close()
