"""block-rearrange (PyBullet): identical cubes on a 4x4 grid, seen from above (paper App. D).

Rules:
* 16 cells of ``cell`` metres centred on the table origin; a cube sits at a cell centre.
* Colours are uniform in RGB [0, 1]; every cube has mesh id 0.
* **pick**: the cube whose centre is nearest to w in x-y, if that distance is at most
  ``pick_threshold`` = sqrt(2) x ``cell`` (0.141 m, the distance to a diagonal neighbour's
  centre, so w between cubes picks the nearest one); otherwise nothing is picked
  (``"missed"``). z is ignored: the height is fixed. The paper says only "within a certain
  threshold"; the threshold was chosen on ``--seed 1`` by the score of uniform random actions
  (benchmarks/results/design-choices.md).
* **satisfied**: a cube is at its goal when it stands in the goal cell, i.e. within
  ``goal_threshold`` = 0.05 m (half a cell) of it.
* **place**: as in the paper (App. D, action space), the cube snaps to the grid cell nearest
  w + Δw, wherever that point lies: a point beyond the grid's square snaps to the nearest edge
  or corner cell. If that cell holds another cube the action is a no-op (``"occupied"``); the
  cube's own cell gives ``"unchanged"``.
* **tasks**: initial cells are random and distinct; goal cells are distinct and, while
  2N <= 16, disjoint from all initial cells. For N > 8 that cannot hold, so each cube's goal
  differs from its own start only (goal cells may then be occupied at the start, and
  ``min_steps`` becomes an upper bound: one move per cube plus one per cycle of blockers).
* ``min_steps`` = number of unsatisfied constraints (exact while 2N <= 16).
"""
from __future__ import annotations

import numpy as np

from ha_msgs_py.envs import ENVS, HORIZON_FACTOR, check_objects

from .base import RearrangeEnv
from .pybullet_scene import BlockScene
from .task import Task

__all__ = ["BlockRearrangeEnv"]


_SPEC = ENVS["block-rearrange"]  # this env's names and constants (ha_msgs_py.envs)


class BlockRearrangeEnv(RearrangeEnv):
    """Gymnasium env ``HA/BlockRearrange-v0``; see the module docstring for the rules.

    Args:
        num_objects: cubes (1..15: a task needs a free cell to move through).
        setting: ``"complete"`` (every cube constrained) or ``"partial"`` (a random subset).
        image_size: square image side (64 in the paper).
        horizon_factor: horizon = ceil(horizon_factor * min_steps).
        render_mode: ``None`` or ``"rgb_array"``.
    """

    grid = 4
    cell = 0.1
    half_extent = 0.04
    z = 0.04  # cube centre height
    pick_threshold = 0.1 * 2 ** 0.5  # sqrt(2) cells: see the module docstring
    goal_threshold = 0.05  # half a cell: the goal cell itself
    oracle_state = _SPEC.oracle_state

    def __init__(self, num_objects: int = 4, setting: str = "complete",
                 image_size: int = _SPEC.image_size, horizon_factor: float = HORIZON_FACTOR,
                 render_mode: str | None = None) -> None:
        # 1..15: a task needs a free cell to move a cube through (ha_msgs_py.envs)
        check_objects(_SPEC.name, num_objects, "num_objects")
        half = self.grid * self.cell / 2
        self.workspace_low = np.array([-half, -half, 0.0])
        self.workspace_high = np.array([half, half, 2 * self.z])
        coords = (np.arange(self.grid) - (self.grid - 1) / 2) * self.cell
        gx, gy = np.meshgrid(coords, coords, indexing="xy")
        #: [16, 3] cell centres, row-major from (-x, -y)
        self.cells = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, self.z)], axis=1)
        super().__init__(num_objects, setting, image_size, horizon_factor, render_mode)

    # ---- world ---------------------------------------------------------------------------
    def _build_world(self) -> None:
        half = self.grid * self.cell / 2
        self.scene = BlockScene(self.num_objects, self.half_extent, eye=(0, 0, 1.0),
                                target=(0, 0, 0),
                                up=(0, 1, 0), half_width=half, image_size=self.image_size)
        self._cell_of = np.zeros(self.num_objects, dtype=np.int64)

    def close(self) -> None:
        self.scene.close()

    def _sample_task(self) -> Task:
        n, cells = self.num_objects, len(self.cells)
        rng = self.np_random
        colors = rng.uniform(0.0, 1.0, size=(n, 3))
        if 2 * n <= cells:
            pick = rng.permutation(cells)[: 2 * n]
            start, goal = pick[:n], pick[n:]
        else:
            start = rng.permutation(cells)[:n]
            goal = rng.permutation(cells)[:n]
            while np.any(goal == start):  # each cube's goal differs from its own start
                goal = rng.permutation(cells)[:n]
        self.scene.set_colors(colors)
        self._cell_of = start.copy()
        constrained = self._choose_constrained(n)
        task = Task(colors=colors, mesh_ids=np.zeros(n, dtype=np.int64),
                    positions=self.cells[start].copy(),
                    goal_positions=self.cells[goal].copy(), constrained=constrained)
        self._goal_cell = goal
        task.min_steps = int((constrained & (start != goal)).sum())
        return task

    def nearest_cell(self, point: np.ndarray) -> int:
        return int(np.argmin(np.linalg.norm(self.cells[:, :2] - point[:2], axis=1)))

    def object_at(self, point: np.ndarray) -> int:
        """Index of the cube within pick_threshold of ``point`` (x-y), or -1."""
        d = np.linalg.norm(self.task.positions[:, :2] - point[:2], axis=1)
        i = int(np.argmin(d))
        return i if d[i] <= self.pick_threshold else -1

    def _apply(self, pick: np.ndarray, place: np.ndarray) -> str:
        i = self.object_at(pick)
        if i < 0:
            return "missed"
        c = self.nearest_cell(place)
        if c == self._cell_of[i]:
            return "unchanged"
        if np.any(self._cell_of == c):
            return "occupied"
        self._cell_of[i] = c
        self.task.positions[i] = self.cells[c]
        return "moved"

    def _render(self, positions, heights, visible):
        return self.scene.render(positions, visible)

    # ---- scripted moves --------------------------------------------------------------------
    def _free_cells(self) -> np.ndarray:
        return np.setdiff1d(np.arange(len(self.cells)), self._cell_of)

    def _jitter(self) -> np.ndarray:
        """A small pick offset (well inside the threshold) so that dataset actions are not
        exact."""
        return np.r_[self.np_random.uniform(-0.01, 0.01, size=2), 0.0]

    def random_move_action(self) -> np.ndarray:
        i = int(self.np_random.integers(self.num_objects))
        free = self._free_cells()
        c = int(self.np_random.choice(free))
        return self.make_action(self.task.positions[i] + self._jitter(), self.cells[c])

    def oracle_action(self) -> np.ndarray:
        """Move a constrained, unsatisfied cube to its goal cell if that cell is free; otherwise
        move the cube that blocks the first such goal to the first free cell (breaks cycles). No
        free cell is then a goal cell: a free goal would have been used first."""
        t = self.task
        todo = [i for i in np.flatnonzero(t.constrained & ~self.satisfied())]
        if not todo:
            return self.make_action(t.positions[0], t.positions[0])  # nothing to do: "unchanged"
        for i in todo:
            if not np.any(self._cell_of == self._goal_cell[i]):
                return self.make_action(t.positions[i], self.cells[self._goal_cell[i]])
        blocker = int(np.flatnonzero(self._cell_of == self._goal_cell[todo[0]])[0])
        return self.make_action(t.positions[blocker], self.cells[self._free_cells()[0]])
