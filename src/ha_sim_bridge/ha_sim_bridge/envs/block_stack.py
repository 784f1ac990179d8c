"""block-stack (PyBullet): cubes in 4 columns of at most 4, seen from the side (paper App. D, Fig.
2c).

The paper's block-stack adds pre- and postconditions to block-rearrange: "blocks can only be
picked if they are at the top of a stack, and blocks can only be placed at a given height if
there is already an object beneath to support it (otherwise it falls)". Here, concretely:

* **Geometry**: ``columns`` = 4 columns ``cell`` = 0.1 m apart along x, ``max_height`` = 4
  levels along z (16 places), cubes of edge 0.08 m. The y (depth) coordinate is fixed at 0.
  Level l holds the cube centre at z = 0.04 + 0.1 l: the level-0 cube rests on the table and a
  2 cm gap separates stacked cubes, so neighbours stay apart in the image (no physics is run;
  the rules are exact and discrete). ``heights`` [N] is the level (0 on the table).
* **Camera**: orthographic, looking along +y at the x-z plane (x to the right, z up), with a
  grey wall behind the columns. 96x96 by default (the paper's size for block-stacking).
* **Workspace**: x in [-0.2, 0.2], z in [0, 0.4]; y in [-0.04, 0.04] (the cubes' depth) only so
  that the action space has no zero-width dimension: **the y of w and of w + Δw is ignored**.
* Colours are uniform in RGB [0, 1]; every cube has mesh id 0.
* **pick**: the cube whose centre is within ``pick_threshold`` (half a cell) of w in x-z, if it
  is the top of its stack; a covered cube (or nothing) there gives ``"missed"``.
* **place**: w + Δw (x-z) outside the workspace gives ``"out_of_workspace"``. Otherwise it
  snaps to the nearest (column, level). The picked cube's own column gives ``"unchanged"``
  (whatever the level, the cube would fall back where it is). A level that holds a cube, or a
  full column, gives ``"occupied"``. A free level falls to the top of that stack: the cube
  lands at level = the stack's height.
* **tasks**: initial stacks drop the cubes, in random order, onto random non-full columns. The
  goal comes from ``goal_moves`` (default N) random top-block moves applied to a copy of the
  start (paper App. D), so some constraints may already hold at reset (Fig. 2c); tasks where
  every constraint holds at reset are redrawn. ``satisfied`` = same column and same level.
* **metric**: the paper's fractional success as it defines it (§4: the change in satisfied
  constraints over those unsatisfied at reset). With goals a few top-block moves from the
  start, about half the constraints hold at reset, so an action that breaks one lowers the
  score: random actions score about -0.01 here (the paper's Rand: +0.02, with no word on
  how many moves its goals are). ``info["newly_satisfied"]``, the share of the constraints
  unsatisfied at reset that hold at the end, is reported beside it and cannot go negative.
  ``reset(options={"start": cols, "goal": cols, "constrained": mask})`` sets a hand-made task.
* **partial setting**: the goal image shows only the constrained cubes at their goal cells, so
  a constrained cube may float where its (unconstrained) support is not drawn. Its support is
  still required: any unconstrained cube may provide it (``stack_world.ANY``).
* ``min_steps`` is the length of a shortest plan (A*, ``stack_world.plan``). Should the search
  exceed ``plan_budget`` it becomes an upper bound: the length of a weighted-A* plan, or
  ``goal_moves`` if shorter (undoing the goal moves solves a drawn task). Drawn tasks never
  came near the budget in our measurements (at most ~1300 expansions, N <= 15).
  ``oracle_action`` follows the plan, so it solves a task in ``min_steps`` steps, inside the
  default horizon of 2 x ``min_steps``.
"""
from __future__ import annotations

import numpy as np

from ha_msgs_py.envs import ENVS, HORIZON_FACTOR, check_objects
from ha_msgs_py.errors import OperationError, UsageError

from . import stack_world as sw
from .base import EDGE_TOLERANCE, RearrangeEnv
from .pybullet_scene import BlockScene
from .task import Task

__all__ = ["BlockStackEnv"]


_SPEC = ENVS["block-stack"]  # this env's names and constants (ha_msgs_py.envs)


class BlockStackEnv(RearrangeEnv):
    """Gymnasium env ``HA/BlockStack-v0``; see the module docstring for the rules.

    Args:
        num_objects: cubes (1..15; 16 would fill every place and leave no legal move).
        setting: ``"complete"`` (every cube constrained) or ``"partial"`` (a random subset).
        image_size: square image side (96 in the paper).
        horizon_factor: horizon = ceil(horizon_factor * min_steps).
        render_mode: ``None`` or ``"rgb_array"``.
        goal_moves: random top-block moves that turn the start into the goal (default N).
    """

    columns = 4
    max_height = 4
    cell = 0.1
    half_extent = 0.04
    pick_threshold = 0.05
    goal_threshold = 0.05
    oracle_state = _SPEC.oracle_state  # height and stack level: the state that preconditions read
    #: A* expansions before falling back to weighted A* (tasks at reset need < 1300 up to N = 15)
    plan_budget = 20000

    def __init__(self, num_objects: int = 4, setting: str = "complete",
                 image_size: int = _SPEC.image_size, horizon_factor: float = HORIZON_FACTOR,
                 render_mode: str | None = None,
                 goal_moves: int | None = None) -> None:
        # 1..15: 16 would fill every place and leave no legal move (ha_msgs_py.envs)
        check_objects(_SPEC.name, num_objects, "num_objects")
        self.goal_moves = int(num_objects if goal_moves is None else goal_moves)
        if self.goal_moves < 1:
            raise UsageError(f"goal_moves must be >= 1, got {self.goal_moves}")
        half_x = self.columns * self.cell / 2
        self.workspace_low = np.array([-half_x, -self.half_extent, 0.0])
        self.workspace_high = np.array([half_x, self.half_extent, self.max_height * self.cell])
        #: [columns] x of each column; [max_height] z of a cube centre at each level
        self.column_x = (np.arange(self.columns) - (self.columns - 1) / 2) * self.cell
        self.level_z = self.half_extent + self.cell * np.arange(self.max_height)
        super().__init__(num_objects, setting, image_size, horizon_factor, render_mode)

    # ---- world ---------------------------------------------------------------------------
    def _build_world(self) -> None:
        half = self.columns * self.cell / 2 + 0.01
        zc = self.max_height * self.cell / 2
        # a 0.2 m deep table: ER_TINY_RENDERER did not draw the front face of a 1 m deep one
        # (0.5 m from the eye) in this side view, which left no ground line
        self.scene = BlockScene(self.num_objects, self.half_extent, eye=(0, -1.0, zc),
                                target=(0, 0, zc),
                                up=(0, 0, 1), half_width=half, image_size=self.image_size,
                                table_half=(0.3, 0.1), backdrop_y=0.1,
                                light_direction=(0.0, -1.0, 0.5))
        self._stacks: sw.Stacks = tuple(() for _ in range(self.columns))
        self._column = np.zeros(self.num_objects, dtype=np.int64)
        self._oracle_next: dict[sw.Stacks, sw.Move] = {}
        self._reset_options: dict = {}

    def close(self) -> None:
        self.scene.close()

    def _layout(self, stacks: sw.Stacks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions [N, 3], levels [N], columns [N]) of a configuration."""
        pos = np.zeros((self.num_objects, 3))
        level = np.zeros(self.num_objects, dtype=np.int64)
        column = np.zeros(self.num_objects, dtype=np.int64)
        for c, col in enumerate(stacks):
            for lv, obj in enumerate(col):
                pos[obj] = (self.column_x[c], 0.0, self.level_z[lv])
                level[obj], column[obj] = lv, c
        return pos, level, column

    def _set_stacks(self, stacks: sw.Stacks) -> None:
        self._stacks = stacks
        self.task.positions, self.task.heights, self._column = self._layout(stacks)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw a task, or take ``options = {"start": ..., "goal": ..., "constrained": ...}``.

        ``start`` and ``goal`` list the columns bottom-up (each object index exactly once);
        ``constrained`` [N] bool is optional (default: drawn for the setting). Colours are
        still drawn from the seed. Raises ValueError on malformed options and
        :class:`stack_world.PlanBudgetExceeded` when no plan to the goal is found.
        """
        self._reset_options = dict(options or {})
        return super().reset(seed=seed, options=options)

    def _sample_task(self) -> Task:
        n, rng = self.num_objects, self.np_random
        colors = rng.uniform(0.0, 1.0, size=(n, 3))
        opts = self._reset_options
        drawn = not ("start" in opts or "goal" in opts)
        start, goal, constrained = self._draw_stacks() if drawn else self._task_from_options(opts)
        self.scene.set_colors(colors)
        goal_pos, goal_level, self._goal_column = self._layout(goal)
        task = Task(colors=colors, mesh_ids=np.zeros(n, dtype=np.int64),
                    positions=np.zeros((n, 3)),
                    goal_positions=goal_pos, constrained=constrained, goal_heights=goal_level)
        self.task, self._goal_stacks = task, goal
        self._goal_spec = sw.StackGoal.from_stacks(goal, constrained)
        self._set_stacks(start)
        self._oracle_next = {}
        moves, exact = self._plan(start)
        task.min_steps = len(moves) if exact or not drawn else min(len(moves), self.goal_moves)
        return task

    def _draw_stacks(self) -> tuple[sw.Stacks, sw.Stacks, np.ndarray]:
        """Random start, goal = ``goal_moves`` random top-block moves later (paper App. D)."""
        n, rng = self.num_objects, self.np_random
        for _ in range(100):
            start = sw.random_stacks(n, self.columns, self.max_height, rng)
            goal = start
            for _ in range(self.goal_moves):
                goal = sw.apply_move(goal, sw.random_move(goal, self.max_height, rng))
            constrained = self._choose_constrained(n)
            if not sw.is_solved(start, sw.StackGoal.from_stacks(goal, constrained)):
                return start, goal, constrained
        raise OperationError("could not draw a block-stack task with an unsatisfied constraint")

    def _task_from_options(self, opts: dict) -> tuple[sw.Stacks, sw.Stacks, np.ndarray]:
        n = self.num_objects
        stacks = []
        for key in ("start", "goal"):
            if key not in opts:
                raise UsageError(f"reset options need both 'start' and 'goal', {key!r} is missing")
            cols = tuple(tuple(int(o) for o in col) for col in opts[key])
            if len(cols) != self.columns or any(len(c) > self.max_height for c in cols):
                raise UsageError(f"{key!r} must be {self.columns} columns of at most "
                                 f"{self.max_height} objects")
            if sorted(o for c in cols for o in c) != list(range(n)):
                raise UsageError(f"{key!r} must hold each object 0..{n - 1} exactly once, got "
                                 f"{cols}")
            stacks.append(cols)
        if "constrained" in opts:
            constrained = np.asarray(opts["constrained"], dtype=bool)
            if constrained.shape != (n,):
                raise UsageError(f"'constrained' must have shape ({n},), got {constrained.shape}")
        else:
            constrained = self._choose_constrained(n)
        return stacks[0], stacks[1], constrained

    def satisfied(self) -> np.ndarray:
        """[N] bool: in its goal column at its goal level."""
        return (self._column == self._goal_column) & (self.task.heights == self.task.goal_heights)

    # ---- actions -------------------------------------------------------------------------
    def object_at(self, point: np.ndarray) -> int:
        """Index of the cube within pick_threshold of ``point`` in x-z, or -1."""
        d = np.linalg.norm(self.task.positions[:, [0, 2]] - point[[0, 2]], axis=1)
        i = int(np.argmin(d))
        return i if d[i] <= self.pick_threshold else -1

    def _is_top(self, obj: int) -> bool:
        col = self._stacks[self._column[obj]]
        return col[-1] == obj

    def _apply(self, pick: np.ndarray, place: np.ndarray) -> str:
        i = self.object_at(pick)
        if i < 0 or not self._is_top(i):
            return "missed"
        xz_low, xz_high = self.workspace_low[[0, 2]], self.workspace_high[[0, 2]]
        if np.any(place[[0, 2]]
                  < xz_low - EDGE_TOLERANCE) or np.any(place[[0, 2]] > xz_high + EDGE_TOLERANCE):
            return "out_of_workspace"
        q = int(np.argmin(np.abs(self.column_x - place[0])))
        level = int(np.argmin(np.abs(self.level_z - place[2])))
        d = int(self._column[i])
        if q == d:
            return "unchanged"
        if level < len(self._stacks[q]) or len(self._stacks[q]) >= self.max_height:
            return "occupied"
        self._set_stacks(sw.apply_move(self._stacks, (d, q)))
        return "moved"

    def _render(self, positions, heights, visible):
        return self.scene.render(positions, visible)

    def cell_centre(self, column: int, level: int) -> np.ndarray:
        """[3] centre of a cube at (column, level)."""
        return np.array([self.column_x[column], 0.0, self.level_z[level]])

    def _move_action(self, move: sw.Move, jitter: np.ndarray | None = None) -> np.ndarray:
        d, q = move
        pick = self.task.positions[self._stacks[d][-1]]
        if jitter is not None:
            pick = pick + jitter
        return self.make_action(pick, self.cell_centre(q, len(self._stacks[q])))

    def random_move_action(self) -> np.ndarray:
        """A uniform top cube moved onto a uniform other non-full column (it lands on top)."""
        move = sw.random_move(self._stacks, self.max_height, self.np_random)
        # a small pick offset (well inside the threshold) so that dataset actions are not exact
        jitter = np.r_[self.np_random.uniform(-0.01, 0.01), 0.0,
                       self.np_random.uniform(-0.01, 0.01)]
        return self._move_action(move, jitter)

    def _plan(self, stacks: sw.Stacks) -> tuple[list[sw.Move], bool]:
        """A shortest plan (exact = True), else a weighted-A* one; remembered for the oracle."""
        try:
            moves, exact = sw.plan(stacks, self._goal_spec, self.max_height,
                                   self.plan_budget), True
        except sw.PlanBudgetExceeded:
            moves = sw.plan(stacks, self._goal_spec, self.max_height, 10 * self.plan_budget,
                            weight=2.0)
            exact = False
        node = stacks
        for mv in moves:
            self._oracle_next[node] = mv
            node = sw.apply_move(node, mv)
        return moves, exact

    def oracle_action(self) -> np.ndarray:
        """The next move of a shortest plan from the ground-truth stacks to the goal (A*).

        Re-plans whenever the stacks left the remembered plan; once solved, it returns an
        ``"unchanged"`` action (the first top cube put back on its own column).
        """
        if sw.is_solved(self._stacks, self._goal_spec):
            d = next(c for c, col in enumerate(self._stacks) if col)
            top = self.task.positions[self._stacks[d][-1]]
            return self.make_action(top, top)
        if self._stacks not in self._oracle_next:
            self._plan(self._stacks)
        return self._move_action(self._oracle_next[self._stacks])
