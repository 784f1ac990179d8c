"""Non-overlapping placement of circular footprints on a rectangular table (robogym-style).

robogym's rearrange places objects by cutting the placement area into a grid of cells sized
by the largest object, putting each object into a random cell, and retrying up to 100 times
before falling back to uniform sampling with overlap checks (libraries.md). This is that
routine for *footprints*: each object is a bounding circle (radius r_i) in x-y, and two objects
overlap when their centres are closer than ``r_i + r_j``. ``clearance`` is extra free space
kept between generated placements, so that a placement stays valid after float32 rounding.

Obstacles are footprints that are already on the table (initial positions, when goals are
placed: paper App. D, "target positions ... don't overlap with each other or any of the
initial positions").
"""
from __future__ import annotations

import numpy as np

from ha_msgs_py.errors import HAError

__all__ = ["PlacementError", "free_mask", "place_footprints"]


class PlacementError(HAError, RuntimeError):
    """No valid placement was found within the trial budget."""


def free_mask(points: np.ndarray, radius: float, others: np.ndarray, other_radii: np.ndarray,
              clearance: float = 0.0) -> np.ndarray:
    """[M] bool: which candidate centres ``points`` [M, 2] keep a circle of ``radius`` clear of
    every circle (``others`` [K, 2], ``other_radii`` [K]) by at least ``clearance``."""
    if len(others) == 0:
        return np.ones(len(points), dtype=bool)
    d = np.linalg.norm(points[:, None, :] - others[None, :, :], axis=2)
    return np.all(d >= radius + other_radii[None, :] + clearance, axis=1)


def _grid_trial(radii, fit, obstacles, obstacle_radii, half, clearance, rng):
    """One grid trial: random grid offset, shuffled cells, jitter inside each cell."""
    cell = 2 * float(max(radii.max(), obstacle_radii.max(initial=0.0))) + clearance
    cols, rows = int(2 * half[0] // cell), int(2 * half[1] // cell)
    if cols * rows < len(radii):
        return None
    origin = -half + rng.uniform(0, 1, size=2) * (2 * half - np.array([cols, rows]) * cell)
    order = rng.permutation(cols * rows)
    centres = origin + cell * (np.stack([order % cols, order // cols], axis=1) + 0.5)
    placed, taken = [], np.zeros(len(centres), dtype=bool)
    others, other_r = obstacles, obstacle_radii
    for i, r in enumerate(radii):
        slack = np.maximum(cell / 2 - r - clearance / 2, 0.0)  # the circle stays in its cell
        for k in np.flatnonzero(~taken):
            p = centres[k] + rng.uniform(-slack, slack, size=2)
            cand = np.stack([p, centres[k]])  # jittered first, then the cell centre
            ok = free_mask(cand, r, others, other_r,
                           clearance) & np.all(np.abs(cand) <= fit[i], axis=1)
            if ok.any():
                placed.append(cand[int(np.argmax(ok))])
                taken[k] = True
                others = np.vstack([others, placed[-1]])
                other_r = np.append(other_r, r)
                break
        else:
            return None
    return np.array(placed)


def _uniform_trial(radii, fit, obstacles, obstacle_radii, clearance, rng, candidates=256):
    """One fallback trial: each object in turn at the first free one of ``candidates`` uniform
    points."""
    placed, others, other_r = [], obstacles, obstacle_radii
    for i, r in enumerate(radii):
        cand = rng.uniform(-fit[i], fit[i], size=(candidates, 2))
        ok = free_mask(cand, r, others, other_r, clearance)
        if not ok.any():
            return None
        placed.append(cand[int(np.argmax(ok))])
        others = np.vstack([others, placed[-1]])
        other_r = np.append(other_r, r)
    return np.array(placed)


def place_footprints(radii: np.ndarray, fit: np.ndarray, half: np.ndarray,
                     rng: np.random.Generator,
                     obstacles: np.ndarray | None = None, obstacle_radii: np.ndarray | None = None,
                     clearance: float = 0.005, trials: int = 100) -> np.ndarray:
    """Centres [N, 2] for N footprints that overlap neither each other nor the obstacles.

    Args:
        radii: [N] bounding-circle radii (m).
        fit: [N, 2] largest |x|, |y| of each centre that keeps its footprint on the table.
        half: [2] table half sizes (m); the grid covers the table.
        rng: the env's ``np_random``.
        obstacles: [M, 2] centres already on the table, with ``obstacle_radii`` [M].
        clearance: free space kept between footprints (m).
        trials: grid trials, then as many uniform trials.

    Raises:
        PlacementError: when every trial fails (the table is too full).
    """
    radii = np.asarray(radii, dtype=np.float64)
    fit, half = np.asarray(fit, dtype=np.float64), np.asarray(half, dtype=np.float64)
    obstacles = (np.zeros((0, 2)) if obstacles is None
                 else np.asarray(obstacles, dtype=np.float64)[:, :2])
    obstacle_radii = (np.zeros(0) if obstacle_radii is None
                      else np.asarray(obstacle_radii, dtype=np.float64))
    if np.any(fit < 0):
        raise PlacementError("an object's footprint is larger than the table")
    for _ in range(trials):
        out = _grid_trial(radii, fit, obstacles, obstacle_radii, half, clearance, rng)
        if out is not None:
            return out
    for _ in range(trials):
        out = _uniform_trial(radii, fit, obstacles, obstacle_radii, clearance, rng)
        if out is not None:
            return out
    raise PlacementError(f"could not place {len(radii)} objects around {len(obstacles)} obstacles")
