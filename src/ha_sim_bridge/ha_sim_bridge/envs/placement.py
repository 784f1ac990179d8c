"""Placement of object footprints on a rectangular table: robogym's fixed grid, and a continuous
variant.

**Fixed grid** (:func:`grid_shape`, :func:`place_in_grid`; ``tabletop-rearrange``):
openai/robogym's ``place_objects_in_grid`` (``robogym/envs/rearrange/common/utils.py``) as the
paper's fork (``alyd/robogymi3``, ``my_place_objects_in_grid``) uses it. The placement area is cut
into ``width // largest object width`` columns and ``height // largest object height`` rows, the
cells are stretched to fill the area, the cells are shuffled, and each object's bounding box is put
with its low corner on its cell's low corner. There is no random grid origin and no jitter (the
fork's jitter lines are commented out), so every position is one of a fixed, finite set per object.
Goals use the same grid with the initial positions' cells removed, so no goal takes an initial cell
and no two goals share one.

**Continuous** (:func:`place_footprints`; ``tabletop-rearrange-continuous``): robogym's rearrange
places objects by cutting the placement area into a grid of cells sized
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

__all__ = ["PlacementError", "free_mask", "place_footprints", "grid_shape", "place_in_grid",
           "cell_corners", "box_free_mask"]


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


def box_free_mask(points: np.ndarray, half: np.ndarray, others: np.ndarray,
                  other_halves: np.ndarray, clearance: float = 0.0) -> np.ndarray:
    """[M] bool: which candidate centres ``points`` [M, 2] keep an axis-aligned box of half sizes
    ``half`` [2] clear of every box (centres ``others`` [K, 2], half sizes ``other_halves``
    [K, 2]) by at least ``clearance`` in x or in y (robogym's ``_is_valid_proposal``; boxes
    that touch do not overlap, and a negative ``clearance`` tolerates that much overlap)."""
    if len(others) == 0:
        return np.ones(len(points), dtype=bool)
    gap = np.abs(points[:, None, :] - others[None, :, :]) - (half[None, None, :]
                                                              + other_halves[None, :, :])
    return np.all(np.any(gap >= clearance, axis=2), axis=1)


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


def grid_shape(half_extents: np.ndarray, half: np.ndarray) -> tuple[int, int, np.ndarray]:
    """robogym's fixed grid for objects of bounding-box ``half_extents`` [N, 2] on a table of
    half sizes ``half`` [2]: ``(columns, rows, cell)``, ``cell`` [2] the stretched cell size (m).

    Columns are ``width // largest width`` and rows ``height // largest height``
    (``place_objects_in_grid``); the cells are then stretched so that the grid covers the table.
    """
    size = 2 * np.asarray(half, dtype=np.float64)
    largest = 2 * np.asarray(half_extents, dtype=np.float64).max(axis=0)
    cols, rows = (int(v) for v in size // largest)
    if cols < 1 or rows < 1:
        raise PlacementError("an object's bounding box is larger than the table")
    return cols, rows, size / np.array([cols, rows])


def cell_corners(cells: np.ndarray, cols: int, cell: np.ndarray, half: np.ndarray) -> np.ndarray:
    """[M, 2] low corners (table frame, m) of the grid cells numbered ``cells`` [M] row-major
    (``cell = row * cols + col``)."""
    cells = np.asarray(cells, dtype=np.int64)
    return -np.asarray(half) + np.stack([cells % cols, cells // cols], axis=1) * cell


def place_in_grid(half_extents: np.ndarray, half: np.ndarray, rng: np.random.Generator,
                  taken: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Centres [N, 2] and cell numbers [N] for N bounding boxes, one per shuffled free cell of
    :func:`grid_shape`'s fixed grid, each box's low corner on its cell's low corner.

    Args:
        half_extents: [N, 2] x-y half sizes of the objects' (rotated) bounding boxes (m).
        half: [2] table half sizes (m); the grid covers the table.
        rng: the env's ``np_random``.
        taken: cell numbers not to use (the initial cells, when goals are placed).

    Raises:
        PlacementError: when the grid has fewer free cells than objects.
    """
    half_extents = np.asarray(half_extents, dtype=np.float64)
    cols, rows, cell = grid_shape(half_extents, half)
    free = np.setdiff1d(np.arange(cols * rows), [] if taken is None else taken)
    if len(free) < len(half_extents):
        raise PlacementError(f"a {cols} x {rows} grid has {len(free)} free cells for "
                             f"{len(half_extents)} objects")
    cells = rng.permutation(free)[:len(half_extents)]
    return cell_corners(cells, cols, cell, half) + half_extents, cells
