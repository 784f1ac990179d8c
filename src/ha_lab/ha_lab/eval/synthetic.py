"""Synthetic entity-set videos of a grid rearrangement world, for tests and benchmarks.

A G x G grid of cells, each seen as one square block of an attention token grid; objects hop
between free cells as in the block-rearrange dataset. The slot layout is the oracle's (objects,
then the background, then empty slots), so graphs built here behave like oracle graphs, and
``noise`` > 0 blurs masks and states the way a learned encoder would. No simulator is needed.

Shapes: E episodes, T frames, K slots, N = tokens^2 attention tokens.
"""
from __future__ import annotations

import numpy as np

from ha_msgs_py.entities import Entities
from ha_msgs_py.errors import UsageError

__all__ = ["GridWorld"]


class GridWorld:
    """Cell geometry and entity rendering of the synthetic grid (see module doc).

    Args:
        grid: cells per side (G); tokens: attention tokens per side (a multiple of G);
        cell: cell size in metres (positions are cell centres, as in block-rearrange).
    """

    def __init__(self, grid: int = 4, tokens: int = 16, cell: float = 0.1) -> None:
        if tokens % grid:
            raise UsageError(f"tokens ({tokens}) must be a multiple of grid ({grid})")
        self.grid, self.tokens, self.cell = grid, tokens, cell
        coords = (np.arange(grid) - (grid - 1) / 2) * cell
        gx, gy = np.meshgrid(coords, coords, indexing="xy")
        self.cells = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.04)], axis=1)  # [G*G, 3]
        b = tokens // grid
        masks = np.zeros((grid * grid, tokens, tokens), np.float32)
        for c in range(grid * grid):
            r, q = divmod(c, grid)
            masks[c, r * b:(r + 1) * b, q * b:(q + 1) * b] = 1.0
        self.masks = masks.reshape(grid * grid, -1)  # [G*G, N]

    @property
    def num_cells(self) -> int:
        return self.grid * self.grid

    def entities(self, cells: np.ndarray, colors: np.ndarray, num_slots: int, noise: float = 0.0,
                 rng: np.random.Generator | None = None) -> Entities:
        """Entities for objects at ``cells`` [..., n] with ``colors`` [..., n, 3] -> [..., K,
        ...]."""
        cells = np.asarray(cells)
        n = cells.shape[-1]
        if num_slots < n + 1:
            raise UsageError(f"{n} objects need at least {n + 1} slots")
        lead = cells.shape[:-1]
        z = np.zeros((*lead, num_slots, 3), np.float32)
        s = np.zeros((*lead, num_slots, 3), np.float32)
        attn = np.zeros((*lead, num_slots, self.masks.shape[1]), np.float32)
        half = self.grid * self.cell / 2
        z[..., :n, :] = colors
        z[..., n, :] = -1.0
        s[..., :n, :] = self.cells[cells] / np.array([half, half, 0.08])
        attn[..., :n, :] = self.masks[cells]
        attn[..., n, :] = 1.0 - attn[..., :n, :].sum(-2)
        if noise > 0:
            rng = rng or np.random.default_rng(0)
            s[..., :n, :] += rng.normal(0.0, noise, s[..., :n, :].shape)
            blur = attn[..., :n + 1, :] + rng.uniform(0.0, noise, attn[..., :n + 1, :].shape)
            attn[..., :n + 1, :] = blur / blur.sum(-2, keepdims=True)
        return Entities(z, s, attn)

    def videos(self, episodes: int, num_objects: int, length: int = 5,
               num_slots: int | None = None,
               noise: float = 0.0, seed: int = 0) -> tuple[Entities, np.ndarray, np.ndarray]:
        """Random-move videos: (entities [E, T, K, ...], actions [E, T-1, 6], moved [E, T-1])."""
        rng = np.random.default_rng(seed)
        n, k = num_objects, (num_slots or num_objects + 1)
        cells = np.zeros((episodes, length, n), np.int64)
        cells[:, 0] = np.argsort(rng.random((episodes, self.num_cells)), axis=1)[:, :n]
        moved = rng.integers(0, n, size=(episodes, length - 1))
        actions = np.zeros((episodes, length - 1, 6), np.float32)
        for t in range(length - 1):
            cur = cells[:, t].copy()
            free = np.ones((episodes, self.num_cells), bool)
            free[np.arange(episodes)[:, None], cur] = False
            choice = np.argmax(rng.random((episodes, self.num_cells)) * free, axis=1)
            pick = self.cells[cur[np.arange(episodes), moved[:, t]]]
            jitter = np.c_[rng.uniform(-0.01, 0.01, (episodes, 2)), np.zeros(episodes)]
            actions[:, t] = np.c_[pick + jitter, self.cells[choice] - pick - jitter]
            cur[np.arange(episodes), moved[:, t]] = choice
            cells[:, t + 1] = cur
        colors = np.repeat(rng.uniform(0, 1, (episodes, 1, n, 3)), length, axis=1)
        return self.entities(cells, colors, k, noise, rng), actions, moved
