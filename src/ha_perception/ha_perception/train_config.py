"""dSLATE's training configuration, the loss weights it implies and its learning-rate schedule.

:mod:`.train` (set-up, resume, processes) and :mod:`.trainer` (the optimisation loop) both read
them, and neither imports the other for them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ha_msgs_py.errors import UsageError

from .device import PRECISIONS

__all__ = ["LossWeights", "TrainConfig", "lr_factor"]


@dataclass(frozen=True)
class LossWeights:
    """The weights of the loss terms (App. B.1; :meth:`.slot_filter.SlotFilter.losses`).

    The defaults are the paper's losses without the prediction term. ``identity`` and ``track``
    are this project's additions; ``pred`` and ``identity`` at 0 are not computed, and ``track``
    weighs a term of spatial slots only.
    """

    pred: float = 0.0  #: decoder loss on the dynamics' priors ĥ_{t+1}
    consistency: float = 1.0  #: Σ (h_{t+1} − ĥ_{t+1})²
    identity: float = 0.0  #: InfoNCE of z across frames (Alg. 2's align, trained)
    identity_temperature: float = 0.1  #: its logits are -||z_i - z_j||² / temperature
    track: float = 1.0  #: spatial slots: the dynamics' ŝ toward the paired slot of the next frame


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation and bookkeeping (Table 5 for ``paper``)."""

    batch_size: int = 8  #: videos per step (per process)
    lr: float = 4e-4  #: peak lr of everything but the dVAE
    warmup_steps: int = 1000  #: linear warmup of that lr
    lr_decay: str = "cosine"  #: "cosine" (to lr_min_ratio over the run) or "none"
    lr_min_ratio: float = 0.1
    grad_clip: float = 1.0  #: clipping by the infinity norm of the gradients (SLATE)
    pred_weight: float = 0.0  #: decoder loss on the dynamics' priors ĥ_{t+1}
    consistency_weight: float = 1.0  #: Σ (h_{t+1} − ĥ_{t+1})²
    identity_weight: float = 0.0  #: InfoNCE of z across frames (LossWeights.identity)
    identity_temperature: float = 0.1  #: its logits are -||z_i - z_j||² / temperature
    track_weight: float = 1.0  #: spatial slots: the dynamics' ŝ toward the paired slot of the next frame
    init: str | None = None  #: start from these weights (a checkpoint dir or model.pt): fine-tuning
    independent_steps: int = 0  #: first steps with every frame from fresh slots (no dynamics)
    steps: int | None = None  #: stop after this many steps ...
    minutes: float | None = None  #: ... or this much training wall-clock, whichever first
    epochs: int | None = None  #: (paper) steps = epochs * episodes / (batch * world)
    seed: int = 0
    eval_interval: int = 250  #: steps between held-out evaluations
    eval_episodes: int = 64  #: held-out videos per evaluation
    checkpoint_minutes: float = 2.0
    threads: int = 1  #: torch intra-op threads per process
    device: str = "auto"  #: auto | cpu | cuda | cuda:N (ha_perception.device); under torchrun cuda:LOCAL_RANK
    precision: str = "auto"  #: auto (bf16 autocast on CUDA, fp32 on the CPU) | fp32 | bf16

    def __post_init__(self) -> None:
        if self.lr_decay not in ("cosine", "none"):
            raise UsageError(f"lr_decay must be 'cosine' or 'none', got {self.lr_decay!r}")
        if self.batch_size < 1 or self.eval_interval < 1 or self.threads < 1:
            raise UsageError("batch_size, eval_interval and threads must be >= 1")
        if self.precision not in PRECISIONS:
            raise UsageError(f"precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")

    @property
    def loss_weights(self) -> LossWeights:
        """The loss weights: the ``*_weight`` fields and ``identity_temperature``."""
        return LossWeights(pred=self.pred_weight, consistency=self.consistency_weight,
                           identity=self.identity_weight,
                           identity_temperature=self.identity_temperature,
                           track=self.track_weight)


def lr_factor(tc: TrainConfig, step: int, progress: float, warmup: bool) -> float:
    """Multiplier of the peak lr: linear warmup (main group only) times the optional cosine decay."""
    warm = min(1.0, (step + 1) / max(1, tc.warmup_steps)) if warmup else 1.0
    if tc.lr_decay == "none":
        return warm
    p = min(max(progress, 0.0), 1.0)
    return warm * (tc.lr_min_ratio + (1 - tc.lr_min_ratio) * 0.5 * (1 + math.cos(math.pi * p)))
