"""The evaluation protocol's configuration (:class:`EvalConfig`, read by :mod:`.harness`), apart
from the harness so that building ``ha eval``'s flags from it loads neither numpy nor the
methods."""
from __future__ import annotations

from dataclasses import dataclass

from ha_msgs_py.envs import HORIZON_FACTOR
from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import check_fields, described
from ha_msgs_py.vocabulary import SETTINGS

__all__ = ["ANALYSES", "EvalConfig"]

#: the ``ha eval --help`` group of the analyses' fields
ANALYSES = "analyses"


@dataclass(frozen=True)
class EvalConfig:
    """How many episodes, of what, and under which perturbations."""

    objects: tuple[int, ...] = described((4, 5, 6, 7), "object counts to test", range=(1, 64))
    episodes: int = described(100, "episodes per seed", range=(1, 10**9))
    seeds: int = described(10, "seeds; the table reports mean ± s.e. over them",
                           range=(1, 10**6))
    setting: str = described(
        SETTINGS[0], "complete: every object constrained; partial: a random subset in the goal "
                     "image",
        choices=SETTINGS)
    horizon_factor: float = described(
        HORIZON_FACTOR, "horizon = ceil(factor x fewest steps) (Fig. 8 right)",
        range=(0.01, 1000.0), group=ANALYSES)
    action_noise: float = described(
        0.0, "std (m) of Gaussian noise added to w and Δw every step (Fig. 8 left)",
        range=(0.0, 1.0), group=ANALYSES)
    workers: int = described(
        2, "units run at once: worker processes (process executor; 1: in-process), Ray tasks "
           "in flight, or the Slurm array's parallelism", range=(1, 1024))
    unit_episodes: int = described(
        100, "episodes per unit of work (a seed's episodes in ranges of this many; the rows do "
             "not depend on it; fewer spread a small eval over more workers, at a cost per "
             "unit: benchmarks/results/executors.md)", range=(1, 10**6))
    seed: int = described(0, "base seed of all episode seeds", range=(0, 2**63 - 1))
    image_size: int | None = described(
        None, "camera and goal image side in pixels, a multiple of 4; None: the env's (64, or 96 "
              "for block-stack)", range=(4, 4096))
    progress: bool = described(True, "show a progress bar")

    def __post_init__(self) -> None:
        check_fields(self)  # ranges and finite floats (a NaN noise or horizon is refused)
        if self.image_size is not None and self.image_size % 4:
            raise UsageError(f"image_size must be a multiple of 4, got {self.image_size}")
        if self.episodes < 1 or self.seeds < 1 or not self.objects:
            raise UsageError("need episodes >= 1, seeds >= 1 and at least one object count")
        if min(self.objects) < 1:
            raise UsageError(f"object counts must be >= 1, got {min(self.objects)}")
        if self.action_noise < 0 or self.horizon_factor <= 0 or self.workers < 1:
            raise UsageError("need action_noise >= 0, horizon_factor > 0 and workers >= 1")
