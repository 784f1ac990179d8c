"""The cross-entropy method (CEM) on torch: a pure, batched box-constrained minimiser.

Used by the MPC baseline (paper App. C: "10 CEM iterations, an elite ratio of 0.05, and a
population size of 250"). The optimiser knows nothing about models or envs:

    result = optimize(objective, lower, upper, config=CEMConfig(), x0=None, generator=gen)

Shape contract (X is any shape, e.g. [H, A] for an H-step plan of A-d actions):
    lower, upper, x0   [*X]       float tensors, lower < upper elementwise
    objective(x)       x [P, *X] -> cost [P] (lower is better; P = population)
    result.x           [*X]       the lowest-cost sample seen in any iteration
    result.cost        float      its cost

Each iteration samples P candidates from a per-coordinate normal truncated at ±2σ whose σ is
capped so that mean ± 2σ stays inside the box (so no candidate is clipped onto the boundary),
keeps the ``ceil(elite_ratio * P)`` cheapest and moves the mean and variance toward theirs with
momentum ``alpha``. A non-finite cost (NaN, ±inf) counts as +inf so it can never be an elite or
the answer; if every candidate of an iteration is non-finite, ``optimize`` raises
:class:`CEMError` rather than return an arbitrary plan.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from ha_msgs_py.errors import HAError, UsageError

__all__ = ["CEMConfig", "CEMError", "CEMResult", "optimize"]


class CEMError(HAError, RuntimeError):
    """The objective broke its contract or gave no finite cost."""


@dataclass(frozen=True)
class CEMConfig:
    """CEM hyperparameters; defaults are the paper's best MPC setting (App. C)."""

    iterations: int = 10  #: CEM iterations per optimisation
    population: int = 250  #: candidates per iteration
    elite_ratio: float = 0.05  #: fraction of the population kept as elites
    alpha: float = 0.1  #: weight of the old mean/variance in each update (momentum)
    min_std: float = 1e-6  #: floor of σ relative to the box width (keeps sampling alive)

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.population < 1:
            raise UsageError("iterations and population must be >= 1")
        if not 0.0 < self.elite_ratio <= 1.0:
            raise UsageError(f"elite_ratio must be in (0, 1], got {self.elite_ratio}")
        if not 0.0 <= self.alpha < 1.0:
            raise UsageError(f"alpha must be in [0, 1), got {self.alpha}")

    @property
    def num_elites(self) -> int:
        return max(1, math.ceil(self.elite_ratio * self.population))


@dataclass(frozen=True)
class CEMResult:
    x: torch.Tensor  #: [*X] best sample
    cost: float  #: its cost
    mean: torch.Tensor  #: [*X] final sampling mean
    history: tuple[float, ...]  #: best cost after each iteration (non-increasing)


def _check_box(lower: torch.Tensor, upper: torch.Tensor, x0: torch.Tensor | None) -> None:
    if lower.shape != upper.shape:
        raise UsageError(f"lower {tuple(lower.shape)} and upper {tuple(upper.shape)} differ in "
                         f"shape")
    if not torch.all(upper > lower):
        raise UsageError("every upper bound must exceed its lower bound")
    if x0 is not None and (x0.shape != lower.shape or torch.any(x0 < lower)
                           or torch.any(x0 > upper)):
        raise UsageError(f"x0 must have shape {tuple(lower.shape)} and lie in the box")


def _costs(objective: Callable[[torch.Tensor], torch.Tensor],
           samples: torch.Tensor) -> torch.Tensor:
    cost = objective(samples)
    if not isinstance(cost, torch.Tensor) or cost.shape != (samples.shape[0],):
        got = tuple(cost.shape) if isinstance(cost, torch.Tensor) else type(cost).__name__
        raise CEMError(f"objective must return costs [{samples.shape[0]}], got {got}")
    cost = cost.detach().to(torch.float64)
    return torch.where(torch.isfinite(cost), cost, torch.full_like(cost, math.inf))


def _sample(mean, var, lower, upper, n: int, generator) -> torch.Tensor:
    """n samples [n, *X] from N(mean, var) truncated at ±2σ, σ capped to stay in the box."""
    room = torch.minimum(mean - lower, upper - mean) / 2.0
    std = torch.minimum(var.sqrt(), room.clamp_min(0.0))
    noise = torch.empty((n, *mean.shape), dtype=mean.dtype)
    torch.nn.init.trunc_normal_(noise, 0.0, 1.0, -2.0, 2.0, generator=generator)
    return torch.clamp(mean + std * noise, lower, upper)  # the clamp only absorbs rounding


@torch.no_grad()
def optimize(objective: Callable[[torch.Tensor], torch.Tensor], lower: torch.Tensor,
             upper: torch.Tensor, config: CEMConfig = CEMConfig(), x0: torch.Tensor | None = None,
             generator: torch.Generator | None = None) -> CEMResult:
    """Minimise ``objective`` over the box [lower, upper] with CEM (see the module doc)."""
    lower, upper = lower.detach().float(), upper.detach().float()
    _check_box(lower, upper, x0)
    width = upper - lower
    mean = ((lower + upper) / 2.0) if x0 is None else x0.detach().float().clone()
    var = (width / 4.0) ** 2  # ±2σ spans the box from its centre
    floor = (config.min_std * width) ** 2
    best_x, best_cost, history = mean.clone(), math.inf, []
    for _ in range(config.iterations):
        samples = _sample(mean, var, lower, upper, config.population, generator)
        cost = _costs(objective, samples)
        finite = int(torch.isfinite(cost).sum())
        if finite == 0:
            raise CEMError("every CEM candidate had a non-finite cost (NaN or inf)")
        order = torch.argsort(cost)[: min(config.num_elites, finite)]  # never a non-finite elite
        elites = samples[order]
        if cost[order[0]].item() < best_cost:
            best_cost, best_x = float(cost[order[0]]), samples[order[0]].clone()
        history.append(best_cost)
        elite_var = elites.var(dim=0, unbiased=False) if len(elites) > 1 else torch.zeros_like(var)
        mean = config.alpha * mean + (1.0 - config.alpha) * elites.mean(dim=0)
        var = torch.maximum(config.alpha * var + (1.0 - config.alpha) * elite_var, floor)
    return CEMResult(best_x, best_cost, mean, tuple(history))
