"""tabletop-rearrange (MuJoCo): robogym's rearrange as the paper built it, seen from above
(App. D).

Two registered envs share this module: ``tabletop-rearrange`` (:class:`TabletopRearrangeEnv`,
the paper's task on robogym's fixed grid) and ``tabletop-rearrange-continuous``
(:class:`TabletopRearrangeContinuousEnv`, continuous positions: a harder variant beyond the
paper).

The world: a 0.6 x 0.8 m table (x in [-0.3, 0.3], y in [-0.4, 0.4], top at z = 0) with N
objects drawn, with replacement, from the 94 meshes of :mod:`.meshes` and from 13 fixed
colours, each turned by a random angle about z. A mesh is normalised so that its largest
half-extent is 0.05 m (tall thin objects look small from above); with N >= 10 objects every
mesh is further scaled by (10/N)^0.5 (robogym). An object's state is its bounding-box centre;
its z is fixed (resting on the table) and so is its orientation.

Rules:
* **footprint**: on the grid env, an object occupies its x-y bounding box (after its rotation),
  and two objects collide when their boxes overlap (robogym's ``_is_valid_proposal``, which the
  fork's ``is_valid_action`` calls); on the continuous env, the x-y circle of its normalised
  radius about its centre.
* **pick**: the object whose centre is nearest w in x-y, if within ``pick_threshold`` (0.05 m,
  paper; the fork's ``success_threshold`` at its HEAD); z is ignored. Else ``"missed"``.
* **place**: on the grid env the picked object moves by Δw (the fork's ``pick_and_place``:
  ``qpos += Δw``); on the continuous env its centre goes to w + Δw. Either keeps z and
  orientation. ``"out_of_workspace"`` if its footprint's x-y bounding box (after its rotation)
  would leave the table; ``"unchanged"`` if it would stay where it is; ``"occupied"`` if its
  footprint would overlap another object's. With picks at object centres the two agree; the
  grid env follows the fork, which scored higher on ``--seed 1`` (benchmarks/results/
  design-choices.md; ``TabletopConfig.place`` chooses).
* **satisfied**: centre within ``pick_threshold`` of the goal in x-y (paper; robogym uses 0.04).
* **tasks** on the grid env: initial centres by robogym's fixed grid (:func:`.placement.
  place_in_grid`: ``width // largest width`` columns, cells stretched to fill the table, shuffled,
  each bounding box on its cell's low corner, no random origin, no jitter); goals on the same
  grid without the initial cells (the fork's ``my_place_objects_in_grid``). Every object gets a
  goal at every count: the paper's text gives every object a constraint in the complete setting,
  while the fork, from 6 objects on, moves only 4 goals and leaves the others' goals on their
  initial positions (the text is followed). The meshes are the paper's 94 (the fork's too: its
  filter of thin meshes is switched off). A grid with fewer than 2N cells (very large objects)
  redraws the objects.
* **placement area** (grid env): the fork's tasks are placed on robogym's placement area, not
  on the whole table: 0.6075 x 0.58178 m (robogym's ``get_placement_area``, 0.5 x 1.215 by
  0.38 x 1.531 of its table with ``used_table_portion`` 1.0, robogym's default and the fork's
  ``MAKE_ENV_ARGS``; the fork's ``TABLE_WIDTH`` / ``TABLE_HEIGHT``, ``get_placement_bounds`` of
  its ``data_collection_utils.py``), here centred on the table (robogym's sits 0.09 m off its
  table's centre, which only moves it in the image). A place keeps the footprint inside it (the
  fork's ``is_valid_action``). The paper's "the table dimensions are 0.6 by 0.8" is the drawn
  table (widened to cover the area); ``TabletopConfig(placement_area=PAPER_TABLE)`` places the
  tasks on all of it, as this env did before (oracle HA on ``--seed 1``, 4 / 7 objects: 0.525 /
  0.489 there, 0.748 / 0.736 on the fork's area; ``benchmarks/bench_tabletop_variants.py``).
* **object size**: the largest half-extent is 0.05 m, robogym's ``normalized_mesh_size``. The
  fork also multiplies it by ``mesh_scale`` 1.5 (``MAKE_ENV_ARGS``); that is not followed: with
  0.075 m objects robogym's grid has fewer than 2N cells from 6 objects on, so the paper's rule
  that every object gets a goal cannot be placed (the fork moves only 4 objects there); oracle HA
  on ``--seed 1`` scores 0.960 / 0.920 at 4 / 5 objects with it, and 6 and 7 cannot be drawn.
* **image**: the fork renders its ``vision_cam_top`` camera at 256 x 256 and resizes to 64
  (``render_env``; the resize itself is in code the fork does not ship): the grid env renders at
  4 x its image size and area-resizes (``TabletopConfig.render_scale``). Its camera is tilted
  15 degrees towards the robot and frames ~0.91 m; the paper says a bird's eye view, which this
  camera is (straight down, framing the 0.8 m table, ~0.84 m).
* **tasks** on the continuous env: initial centres by a randomised grid with a random origin
  and jitter inside each cell, then uniform sampling (:func:`.placement.place_footprints`); goal
  centres by the same routine with the initial footprints as obstacles. Positions are continuous.
* Either way goals overlap neither each other nor any initial position (paper) and every object
  gets a goal; in the *partial* setting only the constrained ones are drawn in the goal image.
  Moving each unsatisfied object straight to its goal is then always legal, so ``min_steps`` =
  number of unsatisfied constraints is exact.
* **datasets**: the grid env's collector is the fork's demonstration
  (``collect_robogym_data.py``): frame t + 1 moves object t straight to its goal
  (:meth:`TabletopRearrangeEnv.demonstration_action`), so every transition is a cell-to-cell
  move. The continuous env's is :meth:`~TabletopRearrangeEnv.random_move_action` (a random object
  to a uniformly random free place).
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

import dataclasses
import math

import numpy as np

from ha_msgs_py.envs import ENVS, HORIZON_FACTOR, check_objects
from ha_msgs_py.errors import OperationError, UsageError

from .base import EDGE_TOLERANCE, RearrangeEnv
from .meshes import SHAPE_IDS, YCB_IDS, MeshLibrary
from .mujoco_scene import TabletopScene
from .placement import PlacementError, grid_shape, place_footprints, place_in_grid
from .tabletop_config import COLORS, FORK_PLACEMENT_AREA, TabletopConfig
from .tabletop_moves import TabletopMoves
from .task import Task

__all__ = ["TabletopRearrangeEnv", "TabletopRearrangeContinuousEnv"]

_SPEC = ENVS["tabletop-rearrange"]  # this env's names and constants (ha_msgs_py.envs)
#: m of overlap two boxes may show and still count as touching (float32 actions round positions)
_TOUCH = 1e-6


class TabletopRearrangeEnv(TabletopMoves, RearrangeEnv):
    """Gymnasium env ``HA/TabletopRearrange-v0``: the paper's task on robogym's fixed grid; see
    the module docstring for the rules.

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
    #: ``"grid"`` (robogym's fixed grid, box footprints) or ``"continuous"`` (circle footprints)
    placement = "grid"
    #: what a place means unless ``TabletopConfig.place`` says (the module doc says why)
    default_place = "displacement"
    #: x-y size (m) of the placement area unless ``TabletopConfig.placement_area`` says;
    #: ``None``: the whole table
    default_placement_area: tuple[float, float] | None = FORK_PLACEMENT_AREA
    #: render scale unless ``TabletopConfig.render_scale`` says (the fork: 256 px for 64)
    default_render_scale = 4

    def __init__(self, num_objects: int = 4, setting: str = "complete",
                 image_size: int = _SPEC.image_size, horizon_factor: float = HORIZON_FACTOR,
                 render_mode: str | None = None, mesh_set: str = "all",
                 config: TabletopConfig | None = None) -> None:
        check_objects(_SPEC.name, num_objects, "num_objects")  # ha_msgs_py.envs
        self.config = config or TabletopConfig()
        self.mesh_set = mesh_set
        self.library = MeshLibrary(self.config.meshes)
        self._pools = self._mesh_pools(mesh_set)
        self.pick_threshold = self.goal_threshold = float(self.config.pick_threshold)
        #: ``"absolute"`` or ``"displacement"`` (:class:`TabletopConfig`)
        self.place = self.config.place or self.default_place
        area = self.config.placement_area or self.default_placement_area
        #: half sizes (m) of the placement area: where tasks are placed and objects must stay
        self.table_half = (np.asarray(area, dtype=np.float64) / 2 if area is not None
                           else np.asarray(self.config.scene.table_half, dtype=np.float64))
        hx, hy = self.table_half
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
        scene = self.config.scene  # the drawn table covers the placement area
        cover = tuple(float(h) for h in np.maximum(scene.table_half, self.table_half))
        if cover != tuple(scene.table_half):
            scene = dataclasses.replace(scene, table_half=cover)
        scale = self.config.render_scale or self.default_render_scale
        self.scene = TabletopScene(meshes, self.object_scale, self.num_objects, self.image_size,
                                   scene, supersample=scale)
        self._yaw = np.zeros(self.num_objects)
        self._radii = np.zeros(self.num_objects)
        self._fit = np.zeros((self.num_objects, 2))
        self._box = np.zeros((self.num_objects, 2))  # x-y bounding-box half sizes (rotated)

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
            box = np.array([m.footprint_half_extents(a) * s for m, a in zip(meshes, yaw)])
            fit = self.table_half - box
            try:
                if self.placement == "grid":
                    start, goal = self._grid_task(box)
                else:
                    start = place_footprints(radii, fit, self.table_half, rng,
                                             clearance=c.clearance, trials=c.placement_trials)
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
        self._box = box
        self.scene.set_objects(mesh_ids, colors)
        task = Task(colors=colors, mesh_ids=mesh_ids.astype(np.int64), positions=np.c_[start, z],
                    goal_positions=np.c_[goal, z], constrained=self._choose_constrained(n))
        task.min_steps = int((task.constrained & ~self._satisfied_for(task)).sum())
        return task

    def _grid_task(self, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Initial and goal centres [N, 2] on robogym's fixed grid; goals skip initial cells."""
        cols, rows, _ = grid_shape(box, self.table_half)
        if cols * rows < 2 * len(box):
            raise PlacementError(f"a {cols} x {rows} grid cannot hold {len(box)} objects and "
                                 "their goals")
        start, cells = place_in_grid(box, self.table_half, self.np_random)
        goal, _ = place_in_grid(box, self.table_half, self.np_random, taken=cells)
        return start, goal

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
        ``xy``, to a nanometre on the continuous env and to ``EDGE_TOLERANCE`` on the grid, where
        an object in an edge cell touches the edge and a float32 action rounds its place."""
        tol = EDGE_TOLERANCE if self.placement == "grid" else 1e-9
        return bool(np.all(np.abs(np.asarray(xy)[:2]) <= self._fit[i] + tol))

    def blockers(self, i: int, xy: np.ndarray) -> np.ndarray:
        """Indices of the other objects whose footprint overlaps object i's footprint at ``xy``."""
        others = np.delete(np.arange(self.num_objects), i)
        point = np.asarray(xy, dtype=np.float64)[None, :2]
        if self.placement == "grid":  # boxes overlap by more than _TOUCH in x and in y
            gap = (np.abs(self.task.positions[others, :2] - point)
                   - (self._box[i] + self._box[others]))
            return others[np.all(gap < -_TOUCH, axis=1)]
        d = np.linalg.norm(self.task.positions[others, :2] - point, axis=1)
        return others[d < self._radii[i] + self._radii[others]]

    def _apply(self, pick: np.ndarray, place: np.ndarray) -> str:
        i = self.object_at(pick)
        if i < 0:
            return "missed"
        if self.place == "displacement":  # the fork's qpos += Δw
            place = self.task.positions[i] + (place - pick)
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


class TabletopRearrangeContinuousEnv(TabletopRearrangeEnv):
    """Gymnasium env ``HA/TabletopRearrangeContinuous-v0``: continuous positions and circle
    footprints, a harder variant beyond the paper (the module docstring gives the rules)."""

    placement = "continuous"
    default_place = "absolute"
    default_placement_area = None
    default_render_scale = 1
