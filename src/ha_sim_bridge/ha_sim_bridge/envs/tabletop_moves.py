"""tabletop-rearrange's scripted moves: the dataset collectors' and the oracle's actions.

A mixin of :class:`.tabletop.TabletopRearrangeEnv` (and so of its continuous variant), which
owns the rules these moves obey (``fits_table``, ``blockers``, the footprints).
"""
from __future__ import annotations

import numpy as np

from .placement import box_free_mask, free_mask

__all__ = ["TabletopMoves"]


class TabletopMoves:
    """Random moves, demonstrations and the oracle on the tabletop envs (ground truth only)."""

    def _free_spots(self, i: int, candidates: np.ndarray, avoid_goals: bool = False) -> np.ndarray:
        """The rows of ``candidates`` [M, 2] where object i fits the table and overlaps no other
        object (by ``clearance``), nor, with ``avoid_goals``, an unsatisfied constrained goal."""
        t, c = self.task, self.config.clearance
        others = np.delete(np.arange(self.num_objects), i)
        ok = np.all(np.abs(candidates) <= self._fit[i], axis=1)
        ok &= self._clear_of(i, candidates, t.positions[others, :2], others, c)
        if avoid_goals:
            todo = np.flatnonzero(t.constrained & ~self.satisfied())
            todo = todo[todo != i]
            ok &= self._clear_of(i, candidates, t.goal_positions[todo, :2], todo, c)
        return candidates[ok]

    def _clear_of(self, i: int, candidates: np.ndarray, centres: np.ndarray, objects: np.ndarray,
                  clearance: float) -> np.ndarray:
        """[M] bool: object i's footprint at each candidate keeps ``clearance`` from the
        footprints of ``objects`` centred at ``centres``."""
        if self.placement == "grid":
            return box_free_mask(candidates, self._box[i], centres, self._box[objects], clearance)
        return free_mask(candidates, self._radii[i], centres, self._radii[objects], clearance)

    def _lattice(self, step: float = 0.01) -> np.ndarray:
        hx, hy = self.table_half
        gx, gy = np.meshgrid(np.arange(-hx, hx + 1e-9, step), np.arange(-hy, hy + 1e-9, step))
        return np.stack([gx.ravel(), gy.ravel()], axis=1)

    def _pick_point(self, i: int) -> np.ndarray:
        """Object i's centre, offset by a small random jitter when that still picks i."""
        p = self.task.positions[i].copy()
        j = self.config.pick_jitter
        jittered = p + np.r_[self.np_random.uniform(-j, j, size=2), 0.0]
        return jittered if self.object_at(jittered) == i else p

    def random_move_action(self) -> np.ndarray:
        """Move a random object to a uniformly random free place on the table.

        Objects are tried in a random order until one has a free place (on a crowded table
        some may have none); if none has, the action is an ``"unchanged"`` no-op."""
        rng, t = self.np_random, self.task
        for i in rng.permutation(self.num_objects):
            free = self._free_spots(i, rng.uniform(-self._fit[i], self._fit[i], size=(256, 2)))
            if not len(free):
                free = self._free_spots(i, self._lattice())
                free = free[rng.permutation(len(free))]
            if len(free):
                pick, place = self._pick_point(i), np.r_[free[0], t.positions[i, 2]]
                if self.place == "displacement":  # the object moves by Δw: keep its target
                    place = place + (pick - t.positions[i])
                return self.make_action(pick, place)
        return self.make_action(t.positions[0], t.positions[0])

    def demonstration_action(self, k: int) -> np.ndarray:
        """Pick object k at its centre and place it at its goal (the fork's
        ``compute_action``: pick = position, Δw = goal - position). A dataset episode of the
        demonstration collector moves objects 0, 1, 2, ... in order this way."""
        t = self.task
        return self.make_action(t.positions[k], np.r_[t.goal_positions[k, :2], t.positions[k, 2]])

    def oracle_action(self) -> np.ndarray:
        """Move an unsatisfied constrained object to its goal if its footprint is free there;
        otherwise move an object blocking the first such goal to the nearest free spot that
        keeps clear of every unsatisfied goal. Deterministic; reads only ground truth."""
        t = self.task
        todo = np.flatnonzero(t.constrained & ~self.satisfied())
        if not len(todo):
            return self.make_action(t.positions[0], t.positions[0])  # nothing to do: "unchanged"
        for i in todo:
            if (not len(self.blockers(i, t.goal_positions[i]))
                and self.fits_table(i, t.goal_positions[i])):
                return self.make_action(t.positions[i],
                                        np.r_[t.goal_positions[i, :2], t.positions[i, 2]])
        i = next((int(k) for k in todo if len(self.blockers(k, t.goal_positions[k]))),
                 int(todo[0]))
        blocking = self.blockers(i, t.goal_positions[i])
        if not len(blocking):  # a goal off the table (never sampled): nothing useful to move
            return self.make_action(t.positions[i], t.goal_positions[i])
        b = int(blocking[0])
        lattice = self._lattice()
        spots = self._free_spots(b, lattice, avoid_goals=True)
        if not len(spots):
            spots = self._free_spots(b, lattice)
        if not len(spots):  # jammed table: this action is an "occupied" no-op
            return self.make_action(t.positions[i], t.goal_positions[i])
        best = spots[int(np.argmin(np.linalg.norm(spots - t.positions[b, :2], axis=1)))]
        return self.make_action(t.positions[b], np.r_[best, t.positions[b, 2]])
