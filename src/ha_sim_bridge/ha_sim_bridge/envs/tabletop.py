"""tabletop-rearrange (MuJoCo): robogym's rearrange re-created, seen from above (paper App. D).

The world: a 0.6 x 0.8 m table (x in [-0.3, 0.3], y in [-0.4, 0.4], top at z = 0) with N
objects drawn, with replacement, from the 94 meshes of :mod:`.meshes` and from 13 fixed
colours, each turned by a random angle about z. A mesh is normalised so that its largest
half-extent is 0.05 m (tall thin objects look small from above); with N >= 10 objects every
mesh is further scaled by (10/N)^0.5 (robogym). An object's state is its bounding-box centre;
its z is fixed (resting on the table) and so is its orientation.

Rules:
* **footprint**: an object occupies the x-y circle of its normalised radius about its centre.
* **pick**: the object whose centre is nearest w in x-y, if within ``pick_threshold`` (0.05 m,
  paper); z is ignored. Else ``"missed"``.
* **place**: the object moves to w + Δw in x-y, keeping z and orientation.
  ``"out_of_workspace"`` if its footprint's x-y bounding box (after its rotation) would leave
  the table, which includes any place point off the table; ``"unchanged"`` if the place is its
  own centre; ``"occupied"`` if its footprint circle would overlap another object's.
* **satisfied**: centre within ``pick_threshold`` of the goal in x-y (paper; robogym uses 0.04).
* **tasks**: initial centres by robogym's grid placement (:mod:`.placement`); goal centres by
  the same routine with the initial footprints as obstacles, so goals overlap neither each
  other nor any initial position (paper). Every object gets a goal; in the *partial* setting
  only the constrained ones are drawn in the goal image. Moving each unsatisfied object
  straight to its goal is then always legal, so ``min_steps`` = number of unsatisfied
  constraints is exact.
* **meshes**: ``mesh_set="all"`` draws, per episode, the YCB-only / shapes-only / mixed pool with
  p = ``mesh_mixture``. The default (0, 0, 1) follows the paper (App. D: "uniformly sampled from
  a set of 94 meshes"): every object is drawn uniformly from all 94. robogym's own rearrange
  mixes the three pools 0.3 / 0.3 / 0.4 (:data:`ROBOGYM_MESH_MIXTURE`). ``"ycb"`` and
  ``"shapes"`` use one pool (shapes need no mesh cache).

The camera looks straight down from 1 m over the table centre (:mod:`.mujoco_scene`); image
rows run from +y (top) to -y, columns from -x to +x. ``info`` adds ``yaw`` [N] (rad) and
``radii`` [N] (footprint radii, m) to the base keys.
"""
from __future__ import annotations

import math

import numpy as np

from ha_msgs_py.envs import ENVS, check_objects
from ha_msgs_py.errors import OperationError, UsageError

from .base import RearrangeEnv
from .meshes import SHAPE_IDS, YCB_IDS, MeshLibrary
from .mujoco_scene import TabletopScene
from .placement import PlacementError, free_mask, place_footprints
from .tabletop_config import COLORS, TabletopConfig
from .task import Task

__all__ = ["TabletopRearrangeEnv"]

_SPEC = ENVS["tabletop-rearrange"]  # this env's names and constants (ha_msgs_py.envs)


class TabletopRearrangeEnv(RearrangeEnv):
    """Gymnasium env ``HA/TabletopRearrange-v0``; see the module docstring for the rules.

    Args:
        num_objects: objects on the table (tested up to 12; 40 still place, at seconds per reset).
        setting: ``"complete"`` (every object constrained) or ``"partial"`` (a random subset).
        image_size: square image side (64 in the paper).
        horizon_factor: horizon = ceil(horizon_factor * min_steps).
        render_mode: ``None`` or ``"rgb_array"``.
        mesh_set: ``"all"`` (94 meshes), ``"ycb"`` (78) or ``"shapes"`` (16).
        config: rules and look; defaults to :class:`TabletopConfig`.
    """

    oracle_state = _SPEC.oracle_state

    def __init__(self, num_objects: int = 4, setting: str = "complete",
                 image_size: int = _SPEC.image_size, horizon_factor: float = 2.0,
                 render_mode: str | None = None, mesh_set: str = "all",
                 config: TabletopConfig | None = None) -> None:
        check_objects(_SPEC.name, num_objects, "num_objects")  # ha_msgs_py.envs
        self.config = config or TabletopConfig()
        self.mesh_set = mesh_set
        self.library = MeshLibrary(self.config.meshes)
        self._pools = self._mesh_pools(mesh_set)
        self.pick_threshold = self.goal_threshold = float(self.config.pick_threshold)
        hx, hy = self.config.scene.table_half
        self.table_half = np.array([hx, hy])
        height = 2 * self.config.meshes.half_extent
        self.workspace_low = np.array([-hx, -hy, 0.0])
        self.workspace_high = np.array([hx, hy, height])
        #: every mesh is multiplied by this (robogym: (10/n)^0.5 from 10 objects on)
        self.object_scale = min(1.0, math.sqrt(10.0 / max(1, num_objects)))
        super().__init__(num_objects, setting, image_size, horizon_factor, render_mode)

    def _mesh_pools(self, mesh_set: str) -> list[tuple[int, ...]]:
        ids = MeshLibrary.ids(mesh_set)  # validates mesh_set
        if mesh_set != "all":
            return [ids]
        p = np.asarray(self.config.mesh_mixture, dtype=np.float64)
        if p.shape != (3,) or np.any(p < 0) or not np.isclose(p.sum(), 1.0):
            raise UsageError(f"mesh_mixture must be 3 probabilities summing to 1, "
                             f"got {self.config.mesh_mixture}")
        return [YCB_IDS, SHAPE_IDS, ids]

    # ---- world ---------------------------------------------------------------------------
    def _build_world(self) -> None:
        ids = sorted(set().union(*self._pools))
        meshes = [self.library.get(i) for i in ids]
        self.scene = TabletopScene(meshes, self.object_scale, self.num_objects, self.image_size,
                                   self.config.scene)
        self._yaw = np.zeros(self.num_objects)
        self._radii = np.zeros(self.num_objects)
        self._fit = np.zeros((self.num_objects, 2))

    def close(self) -> None:
        scene = getattr(self, "scene", None)  # absent if __init__ failed before the scene
        if scene is not None:
            scene.close()

    def _draw_meshes(self) -> np.ndarray:
        rng, pools = self.np_random, self._pools
        k = 0 if len(pools) == 1 else int(rng.choice(3, p=self.config.mesh_mixture))
        pool = np.asarray(pools[k])
        return pool[rng.integers(len(pool), size=self.num_objects)]

    def _sample_task(self) -> Task:
        n, rng, c = self.num_objects, self.np_random, self.config
        for _ in range(c.task_attempts):
            mesh_ids = self._draw_meshes()
            colors = COLORS[rng.integers(len(COLORS), size=n)]
            yaw = rng.uniform(0.0, 2 * np.pi, size=n)
            meshes = [self.library.get(m) for m in mesh_ids]
            s = self.object_scale
            radii = np.array([m.radius * s for m in meshes])
            fit = self.table_half - np.array([m.footprint_half_extents(a) * s
                                              for m, a in zip(meshes, yaw)])
            try:
                start = place_footprints(radii, fit, self.table_half, rng, clearance=c.clearance,
                                         trials=c.placement_trials)
                goal = place_footprints(radii, fit, self.table_half, rng, obstacles=start,
                                        obstacle_radii=radii, clearance=c.clearance,
                                        trials=c.placement_trials)
            except PlacementError:
                continue  # too crowded for these objects: draw others, as robogym resamples
            break
        else:
            raise OperationError(f"could not place {n} objects and their goals on the table "
                               f"after {c.task_attempts} draws")
        z = np.array([m.half_extents[2] * s for m in meshes])
        self._yaw, self._radii, self._fit = yaw, radii, fit
        self.scene.set_objects(mesh_ids, colors)
        task = Task(colors=colors, mesh_ids=mesh_ids.astype(np.int64), positions=np.c_[start, z],
                    goal_positions=np.c_[goal, z], constrained=self._choose_constrained(n))
        task.min_steps = int((task.constrained & ~self._satisfied_for(task)).sum())
        return task

    def _satisfied_for(self, task: Task) -> np.ndarray:
        d = np.linalg.norm(task.positions[:, :2] - task.goal_positions[:, :2], axis=1)
        return d <= self.goal_threshold

    def _render(self, positions, heights, visible):
        return self.scene.render(positions, self._yaw, visible)

    # ---- rules ---------------------------------------------------------------------------
    def object_at(self, point: np.ndarray) -> int:
        """Index of the object whose centre is nearest ``point`` in x-y, if within pick_threshold;
        else -1."""
        d = np.linalg.norm(self.task.positions[:, :2] - np.asarray(point, dtype=np.float64)[:2],
                           axis=1)
        i = int(np.argmin(d))
        return i if d[i] <= self.pick_threshold else -1

    def fits_table(self, i: int, xy: np.ndarray) -> bool:
        """Whether object i's footprint bounding box stays on the table with its centre at
        ``xy``."""
        return bool(np.all(np.abs(np.asarray(xy)[:2]) <= self._fit[i] + 1e-9))

    def blockers(self, i: int, xy: np.ndarray) -> np.ndarray:
        """Indices of the other objects whose footprint overlaps object i's footprint at ``xy``."""
        others = np.delete(np.arange(self.num_objects), i)
        d = np.linalg.norm(self.task.positions[others, :2] - np.asarray(xy)[:2], axis=1)
        return others[d < self._radii[i] + self._radii[others]]

    def _apply(self, pick: np.ndarray, place: np.ndarray) -> str:
        i = self.object_at(pick)
        if i < 0:
            return "missed"
        if not self.fits_table(i, place):
            return "out_of_workspace"
        if np.linalg.norm(place[:2] - self.task.positions[i, :2]) <= 1e-6:  # float32 actions
            return "unchanged"
        if len(self.blockers(i, place)):
            return "occupied"
        self.task.positions[i, :2] = place[:2]
        return "moved"

    def _info(self) -> dict:
        info = super()._info()
        info["yaw"] = self._yaw.astype(np.float32).copy()
        info["radii"] = self._radii.astype(np.float32).copy()
        return info

    # ---- scripted moves --------------------------------------------------------------------
    def _free_spots(self, i: int, candidates: np.ndarray, avoid_goals: bool = False) -> np.ndarray:
        """The rows of ``candidates`` [M, 2] where object i fits the table and overlaps no other
        object (by ``clearance``), nor, with ``avoid_goals``, an unsatisfied constrained goal."""
        t, c = self.task, self.config.clearance
        others = np.delete(np.arange(self.num_objects), i)
        ok = np.all(np.abs(candidates) <= self._fit[i], axis=1)
        ok &= free_mask(candidates, self._radii[i], t.positions[others, :2], self._radii[others],
                        c)
        if avoid_goals:
            todo = np.flatnonzero(t.constrained & ~self.satisfied())
            todo = todo[todo != i]
            ok &= free_mask(candidates, self._radii[i], t.goal_positions[todo, :2],
                            self._radii[todo], c)
        return candidates[ok]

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
                return self.make_action(self._pick_point(i), np.r_[free[0], t.positions[i, 2]])
        return self.make_action(t.positions[0], t.positions[0])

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
