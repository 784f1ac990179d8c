"""A MuJoCo table, mesh objects and a bird's-eye camera for tabletop-rearrange (paper App. D).

The model is written as MJCF from Python once per env: every mesh the env may draw is an asset
(vertices already multiplied by the env's object scale), and each of the ``num_objects`` object
slots is a mocap body holding one mesh geom. A new task only rewrites ``geom_dataid`` (which
mesh a slot shows), ``geom_rgba`` and the mocap poses, so the model is compiled and the
renderer's GL context created once. No dynamics are stepped: the env's rules are geometric, and
``mj_kinematics`` and ``mj_camlight`` place bodies and camera before each frame.

MuJoCo re-centres a mesh on its centre of mass and principal axes when it compiles it and
puts that transform into the pose of the geom using it; when a slot switches mesh, its geom
pose is therefore set to the new mesh's ``mesh_pos``/``mesh_quat`` so that the body frame stays
the mesh's own (bounding-box-centred) frame.

Frames: the table top is z = 0, x to the right and y up in the image. The camera sits at
``(0, 0, camera_height)`` looking straight down (a perspective camera: as in the paper, objects
look slightly different in different places). Shadows are off: on a CPU the shadow map is
almost all of the frame time (libraries.md).
"""
from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

from ha_msgs_py.errors import OperationError

# MuJoCo picks its GL backend when first imported; headless EGL is the only one that works on
# a display-less machine (libraries.md). An explicit MUJOCO_GL still wins.
os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402
import numpy as np

from .meshes import NormalisedMesh

__all__ = ["SceneConfig", "TabletopScene"]

_HIDDEN = (0.0, 0.0, 10.0)  # above (behind) the camera: never drawn


@dataclass(frozen=True)
class SceneConfig:
    """Look of the tabletop scene.

    Attributes:
        table_half: half sizes of the table top in x and y (m); the paper's table is 0.6 x 0.8.
        camera_height: height of the bird's-eye camera above the table top (m).
        view_margin: how far past the table's long edge the image reaches (m).
        table_rgb: colour of the table top.
        floor_rgb: colour of the floor seen around the table.
    """

    table_half: tuple[float, float] = (0.3, 0.4)
    camera_height: float = 1.0
    view_margin: float = 0.02
    table_rgb: tuple[float, float, float] = (0.55, 0.55, 0.55)
    floor_rgb: tuple[float, float, float] = (0.15, 0.15, 0.18)

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view that shows the whole table plus ``view_margin``."""
        half_view = max(self.table_half) + self.view_margin
        return math.degrees(2 * math.atan(half_view / self.camera_height))


def _numbers(a: np.ndarray) -> str:
    return " ".join(f"{x:.7g}" for x in np.asarray(a).ravel())


class TabletopScene:
    """The rendered tabletop.

    Args:
        meshes: the meshes objects may take (their ``mesh_id`` is what :meth:`set_objects` takes).
        scale: factor applied to every mesh (the env's (10/n)^0.5 for n >= 10 objects).
        num_objects: object slots.
        image_size: square image side (pixels).
        config: table, camera and colours.
        supersample: render at ``supersample`` x ``image_size`` and average each block of
            ``supersample`` x ``supersample`` pixels into one (an area resize, so an object
            smaller than a pixel still tints it); the segmentation takes each block's most
            common label, an object's over the background on a tie. 1: render at the image size.
    """

    def __init__(self, meshes: Sequence[NormalisedMesh], scale: float, num_objects: int,
                 image_size: int, config: SceneConfig | None = None,
                 supersample: int = 1) -> None:
        self.config = config or SceneConfig()
        self.image_size = int(image_size)
        self.supersample = int(supersample)
        if self.supersample < 1:
            raise ValueError(f"supersample must be >= 1, got {supersample}")
        side = self.image_size * self.supersample
        self.num_objects = int(num_objects)
        self._asset_of = {m.mesh_id: k for k, m in enumerate(meshes)}
        self.model = mujoco.MjModel.from_xml_string(self._mjcf(meshes, scale))
        self.data = mujoco.MjData(self.model)
        geom = mujoco.mjtObj.mjOBJ_GEOM
        self._geoms = np.array([mujoco.mj_name2id(self.model, geom, f"object{i}")
                                for i in range(self.num_objects)], dtype=np.int64)
        #: geom id -> object index (-1 for table, floor)
        self._geom_to_object = np.full(self.model.ngeom, -1, dtype=np.int16)
        self._geom_to_object[self._geoms] = np.arange(self.num_objects)
        self._camera = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
        try:
            self.renderer: mujoco.Renderer | None = mujoco.Renderer(self.model, side, side)
        except mujoco.FatalError as exc:
            raise OperationError(f"MuJoCo could not create an offscreen OpenGL context (MUJOCO_GL="
                               f"{os.environ.get('MUJOCO_GL')!r}; 'egl' works headless): "
                               f"{exc}") from exc
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False

    def _mjcf(self, meshes: Sequence[NormalisedMesh], scale: float) -> str:
        c, s = self.config, self.image_size * self.supersample
        assets = "\n".join(
            f'<mesh name="mesh{k}" inertia="shell" vertex="{_numbers(m.vertices * scale)}" '
            f'face="{_numbers(m.faces)}"/>' for k, m in enumerate(meshes))
        bodies = "\n".join(
            f'<body name="body{i}" mocap="true" pos="{_numbers(_HIDDEN)}"><geom name="object{i}" '
            f'type="mesh" mesh="mesh0" contype="0" conaffinity="0"/></body>'
            for i in range(self.num_objects))
        hx, hy = c.table_half
        return f"""<mujoco model="tabletop">
  <compiler inertiafromgeom="false"/>
  <visual><global offwidth="{s}" offheight="{s}"/><quality shadowsize="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0 0 0"/></visual>
  <default><geom contype="0" conaffinity="0"/></default>
  <asset>{assets}</asset>
  <worldbody>
    <light directional="true" pos="0 0 3" dir="0 0 -1" diffuse="0.5 0.5 0.5" specular="0 0 0"
           castshadow="false"/>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -0.03"
          rgba="{_numbers(c.floor_rgb)} 1"/>
    <geom name="table" type="box" size="{hx} {hy} 0.01" pos="0 0 -0.01"
          rgba="{_numbers(c.table_rgb)} 1"/>
    <camera name="top" pos="0 0 {c.camera_height}" xyaxes="1 0 0 0 1 0" fovy="{c.fovy_deg:.6f}"/>
    {bodies}
  </worldbody>
</mujoco>"""

    def set_objects(self, mesh_ids: np.ndarray, colors: np.ndarray) -> None:
        """Give slot i the mesh ``mesh_ids[i]`` and the colour ``colors[i]`` ([N], [N, 3])."""
        m = self.model
        for g, mid, rgb in zip(self._geoms, mesh_ids, colors):
            k = self._asset_of[int(mid)]
            m.geom_dataid[g] = k
            m.geom_pos[g] = m.mesh_pos[k]
            m.geom_quat[g] = m.mesh_quat[k]
            m.geom_rgba[g] = (*np.asarray(rgb, dtype=np.float64), 1.0)

    def render(self, positions: np.ndarray, yaw: np.ndarray,
               visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pose the objects (``positions`` [N, 3], ``yaw`` [N] rad, ``visible`` [N] bool) and
        render.

        Returns ``(rgb uint8 [H, W, 3], segmentation int16 [H, W])``, -1 where no object is seen.
        """
        if self.renderer is None:
            raise OperationError("the scene is closed")
        d = self.data
        for i in range(self.num_objects):
            d.mocap_pos[i] = positions[i] if visible[i] else _HIDDEN
            d.mocap_quat[i] = (math.cos(yaw[i] / 2), 0.0, 0.0, math.sin(yaw[i] / 2))
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_camlight(self.model, d)  # camera and light poses (not part of mj_kinematics)
        r = self.renderer
        r.update_scene(d, camera=self._camera)
        rgb = r.render().copy()
        r.enable_segmentation_rendering()
        try:
            ids = r.render()
        finally:
            r.disable_segmentation_rendering()
        is_geom = (ids[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & (ids[..., 0] >= 0)
        seg = np.where(is_geom, self._geom_to_object[np.clip(ids[..., 0], 0, None)], -1)
        if self.supersample > 1:
            return self._area(rgb), self._mode(seg.astype(np.int64))
        return rgb, seg.astype(np.int16)

    def _blocks(self, a: np.ndarray) -> np.ndarray:
        """[S*f, S*f, ...] -> [S, S, f*f, ...]: each output pixel's f x f rendered pixels."""
        s, f = self.image_size, self.supersample
        b = a.reshape(s, f, s, f, *a.shape[2:]).swapaxes(1, 2)
        return b.reshape(s, s, f * f, *a.shape[2:])

    def _area(self, rgb: np.ndarray) -> np.ndarray:
        n = self.supersample ** 2
        total = self._blocks(rgb.astype(np.int32)).sum(axis=2)
        return ((total + n // 2) // n).astype(np.uint8)  # rounded mean

    def _mode(self, seg: np.ndarray) -> np.ndarray:
        labels = self.num_objects + 1  # objects 0..N-1, then the background (-1) as N
        idx = np.where(seg < 0, self.num_objects, seg)
        s = self.image_size
        flat = (np.arange(s * s).reshape(s, s, 1) * labels + self._blocks(idx)).ravel()
        counts = np.bincount(flat, minlength=s * s * labels).reshape(s, s, labels)
        best = counts.argmax(axis=2)  # the first of equal counts: an object before the background
        return np.where(best == self.num_objects, -1, best).astype(np.int16)

    def world_to_pixel(self, points: np.ndarray) -> np.ndarray:
        """Project table-frame points [M, 3] (m) to continuous (row, col) pixel coordinates [M, 2].

        Pixel (r, c) covers [r, r + 1) x [c, c + 1); row 0 is the image top (+y).
        """
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        half = self.image_size / 2
        focal = half / math.tan(math.radians(self.config.fovy_deg) / 2)
        depth = self.config.camera_height - p[:, 2]
        return np.stack([half - focal * p[:, 1] / depth, half + focal * p[:, 0] / depth], axis=1)

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
