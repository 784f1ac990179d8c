"""tabletop-rearrange's rules and look: its config, object colours and mesh-pool mixtures.

:mod:`.tabletop` is the env that follows them (the module docstring there gives the rules).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ha_msgs_py.errors import UsageError

from .meshes import MeshConfig
from .mujoco_scene import SceneConfig

#: what a place means (:class:`TabletopConfig` ``place``)
PLACES = ("absolute", "displacement")

__all__ = ["PLACES", "COLORS", "PAPER_MESH_MIXTURE", "ROBOGYM_MESH_MIXTURE", "FORK_PLACEMENT_AREA",
           "PAPER_TABLE", "TabletopConfig"]

#: p of the YCB-only, shapes-only and mixed pools: the paper's uniform draw over all 94 meshes
PAPER_MESH_MIXTURE = (0.0, 0.0, 1.0)
#: robogym rearrange's own pool mixture (YCB-only 0.3, shapes-only 0.3, mixed 0.4)
ROBOGYM_MESH_MIXTURE = (0.3, 0.3, 0.4)

#: x and y size (m) of the area robogym places the fork's tasks in: robogym's placement area on its
#: 1.215 x 1.531 m table with ``used_table_portion`` 1.0, 0.5 x 1.215 by 0.38 x 1.531
#: (``get_placement_area`` of robogym's rearrange simulation; the fork's ``TABLE_WIDTH`` /
#: ``TABLE_HEIGHT`` in ``robogym/scripts/robogym_wrapper.py``)
FORK_PLACEMENT_AREA = (0.6075, 0.58178)
#: x and y size (m) of the paper's table (App. D: "the table dimensions are 0.6 by 0.8")
PAPER_TABLE = (0.6, 0.8)

#: the 13 object colours (RGB), the set the paper's robogym fork draws from: blue, green, red,
#: yellow, magenta, cyan, orange, rose, violet, azure, chartreuse, spring green, indigo
COLORS = np.array([
    [0, 0, 1], [0, 1, 0], [1, 0, 0], [1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 0.5, 0], [1, 0, 0.5],
    [0.5, 0, 1], [0, 0.5, 1], [0.5, 1, 0], [0, 1, 0.5], [0.25, 0, 0.5],
], dtype=np.float64)


@dataclass(frozen=True)
class TabletopConfig:
    """Rules and look of tabletop-rearrange.

    Attributes:
        scene: table, camera and colours of the rendered scene.
        meshes: decimation, normalisation and cache of the mesh library.
        pick_threshold: pick and goal tolerance in x-y (m), paper App. D.
        clearance: free space kept between generated placements (tasks, random moves, oracle) (m).
        mesh_mixture: p of the YCB-only, shapes-only and mixed pools for ``mesh_set="all"``
            (default: the paper's uniform over 94).
        placement_trials: grid trials (then uniform trials) per placement, as robogym.
        task_attempts: redraws of the objects when a placement fails.
        pick_jitter: half-width of the random offset of dataset picks (m).
        placement_area: x and y size (m) of the area, centred on the table, that tasks are placed
            in and that a place must keep an object's footprint inside; ``None``: the env's own
            (the fork's :data:`FORK_PLACEMENT_AREA` on the grid env, the whole table on the
            continuous one). :data:`PAPER_TABLE` places tasks on the paper's whole table.
        render_scale: the scene is rendered at ``render_scale`` times the image size and
            area-resized to it (the fork renders its 64 x 64 images at 256 x 256); ``None``: the
            env's own (4 on the grid env, 1 on the continuous one).
        place: ``"absolute"`` (the picked object's centre goes to w + Δw) or ``"displacement"``
            (it moves by Δw: the paper fork's ``pick_and_place``); ``None``: the env's own
            (displacement on the grid env, absolute on the continuous one).
    """

    scene: SceneConfig = SceneConfig()
    meshes: MeshConfig = MeshConfig()
    pick_threshold: float = 0.05
    clearance: float = 0.005
    mesh_mixture: tuple[float, float, float] = PAPER_MESH_MIXTURE
    placement_trials: int = 100
    task_attempts: int = 20
    pick_jitter: float = 0.01
    place: str | None = None
    placement_area: tuple[float, float] | None = None
    render_scale: int | None = None

    def __post_init__(self) -> None:
        if self.placement_area is not None:
            area = np.asarray(self.placement_area, dtype=np.float64)
            if area.shape != (2,) or not np.all(np.isfinite(area)) or np.any(area <= 0):
                raise UsageError(f"placement_area must be two positive sizes in metres, got "
                                 f"{self.placement_area!r}")
        if self.render_scale is not None and (not isinstance(self.render_scale, int)
                                              or not 1 <= self.render_scale <= 8):
            raise UsageError(f"render_scale must be an integer in 1..8, got "
                             f"{self.render_scale!r}")
        if self.place is not None and self.place not in PLACES:
            raise UsageError(f"place must be one of {', '.join(PLACES)}, got {self.place!r}")
