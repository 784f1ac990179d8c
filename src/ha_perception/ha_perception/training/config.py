"""dSLATE's training configuration (with the loss weights it gives the model) and its
learning-rate schedule.

:mod:`.train` (set-up, resume, processes) and :mod:`.trainer` (the optimisation loop) both read
them, and neither imports the other for them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from math import inf

from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import check_fields, described

from ..core.slot_filter import LossWeights
from ..device import PRECISIONS

__all__ = ["TrainConfig", "lr_factor", "BUDGET", "OPT", "BOOKKEEPING"]

#: the ``ha train --help`` groups of the fields
BUDGET, OPT, BOOKKEEPING = "budget", "optimisation", "bookkeeping"

_WEIGHTS = LossWeights()  # the loss-weight flags default to LossWeights' own defaults


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation and bookkeeping (Table 5 for ``paper``); each field is a ``ha train`` flag."""

    batch_size: int = described(8, "videos per step and process", range=(1, 10**6), group=OPT)
    lr: float = described(4e-4, "peak lr of everything but the dVAE, > 0", range=(0.0, 1.0),
                          group=OPT)
    warmup_steps: int = described(1000, "steps of linear warmup of that lr", range=(0, 10**12),
                                    group=OPT)
    lr_decay: str = described("cosine", "cosine (to lr_min_ratio x lr over the run) or none",
                              choices=("cosine", "none"), group=OPT)
    lr_min_ratio: float = described(
        0.1, "lr at the end of a cosine decay, as a fraction of lr", range=(0.0, 1.0), group=OPT)
    grad_clip: float = described(
        1.0, "clipping by the infinity norm of the gradients (SLATE), > 0", range=(0.0, inf),
        group=OPT)
    pred_weight: float = described(
        _WEIGHTS.pred, "decoder loss on the dynamics' priors ĥ_{t+1}", range=(0.0, inf),
        group=OPT)
    consistency_weight: float = described(
        _WEIGHTS.consistency, "weight of Σ (h_{t+1} − ĥ_{t+1})²", range=(0.0, inf), group=OPT)
    # InfoNCE of fresh last-frame z against frame 0's (LossWeights.identity, Slate.identity_loss)
    identity_weight: float = described(
        _WEIGHTS.identity, "weight of the identity (align) InfoNCE term; 0 = the paper's losses",
        range=(0.0, inf), group=OPT)
    identity_temperature: float = described(
        _WEIGHTS.identity_temperature, "its logits are -||z_i - z_j||² / temperature, > 0",
        range=(0.0, inf), group=OPT)
    track_weight: float = described(
        _WEIGHTS.track,
        "spatial slots: weight of the term that trains the dynamics toward the next frame's slots",
        range=(0.0, inf), group=OPT)
    init: str | None = described(
        None, "fine-tune: start from this checkpoint's weights (same model config)", group=OPT)
    independent_steps: int = described(
        0, "first steps on independent frames (no dynamics)", range=(0, 10**12), group=OPT)
    steps: int | None = described(None, "stop after this many steps", range=(1, 10**12),
                                  group=BUDGET)
    minutes: float | None = described(None, "training wall-clock minutes (> 0)",
                                      range=(0.0, 10.0**8), group=BUDGET)
    epochs: int | None = described(
        None, "(paper) steps = epochs x episodes / (batch x world), at least 1", range=(1, 10**9),
        group=BUDGET)
    seed: int = described(0, "seed of the weights and of the batches", range=(0, 2**32 - 1),
                          group=OPT)
    eval_interval: int = described(250, "steps between held-out evaluations",
                                   range=(1, 10**12), group=BOOKKEEPING)
    eval_episodes: int = described(64, "held-out videos per evaluation", range=(1, 10**9),
                                   group=BOOKKEEPING)
    checkpoint_minutes: float = described(2.0, "minutes between checkpoints (0: every step)",
                                          range=(0.0, 10.0**8), group=BOOKKEEPING)
    threads: int = described(1, "torch threads per process", range=(1, 1024), group=BOOKKEEPING)
    # ha_perception.device; under torchrun cuda:LOCAL_RANK
    device: str = described("auto", "auto (CUDA when there is one, default) | cpu | cuda | cuda:N",
                            group=BOOKKEEPING)
    precision: str = described("auto", "auto: bf16 autocast on CUDA, fp32 on the CPU (default)",
                               choices=PRECISIONS, group=BOOKKEEPING)

    def __post_init__(self) -> None:
        check_fields(self)  # choices, ranges (a budget of 0 steps is none) and finite floats
        # the ranges with an open end (a declared range is closed)
        for name in ("lr", "grad_clip", "identity_temperature", "minutes"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise UsageError(f"{name} must be > 0, got {value}")

    @property
    def loss_weights(self) -> LossWeights:
        """The loss weights: the ``*_weight`` fields and ``identity_temperature``."""
        return LossWeights(pred=self.pred_weight, consistency=self.consistency_weight,
                           identity=self.identity_weight,
                           identity_temperature=self.identity_temperature,
                           track=self.track_weight)


def lr_factor(tc: TrainConfig, step: int, progress: float, warmup: bool) -> float:
    """Multiplier of the peak lr: linear warmup (main group only) times the optional cosine
    decay."""
    warm = min(1.0, (step + 1) / max(1, tc.warmup_steps)) if warmup else 1.0
    if tc.lr_decay == "none":
        return warm
    p = min(max(progress, 0.0), 1.0)
    return warm * (tc.lr_min_ratio + (1 - tc.lr_min_ratio) * 0.5 * (1 + math.cos(math.pi * p)))
