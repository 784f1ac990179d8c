"""A PyBullet scene of coloured cubes and an orthographic camera, shared by the block envs.

No physics is stepped: the block envs' rules (snapping, support, falling) are exact and
discrete, so bodies are teleported with ``resetBasePositionAndOrientation`` and the scene is
only rendered (``ER_TINY_RENDERER``, headless).
"""
from __future__ import annotations

import atexit
import contextlib
import os
import sys
import weakref

import numpy as np

__all__ = ["BlockScene"]


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level writes to stdout and stderr: PyBullet prints its build time on import and
    ``argv[0]=`` on every connect, which would land in a node's log or a CLI's output."""
    import ctypes

    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            yield
    finally:
        libc.fflush(None)  # C stdio buffers what it printed: drop it into /dev/null, not later
        for fd, copy in zip((1, 2), saved):
            os.dup2(copy, fd)
            os.close(copy)


with _quiet_stdout():
    import pybullet as p
    from pybullet_utils import bullet_client

_HIDDEN = (0.0, 0.0, -10.0)  # below the table, outside every camera's view volume

#: the scenes not closed yet: closed at interpreter exit, while pybullet is still importable
#: (BulletClient.__del__ run by the final garbage collection finds the module torn down and
#: prints a traceback)
_OPEN: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _close_open_scenes() -> None:
    for scene in list(_OPEN):
        scene.close()


class BlockScene:
    """``num_objects`` cubes over a flat table, rendered by an orthographic camera.

    Args:
        num_objects: cubes to create.
        half_extent: cube half size (m).
        eye, target, up: camera pose for ``computeViewMatrix``.
        half_width: half the side of the square orthographic view (m).
        image_size: square image side (pixels).
        table_half: half sizes of the table box (m); the table top is z = 0.
        table_rgb: table colour.
        backdrop_y: if set, a vertical wall of ``backdrop_rgb`` stands at this y, as wide as the
            table, so that a side view (block-stack) sees the wall rather than the empty sky.
        light_direction: ``getCameraImage``'s light direction; ``None`` keeps PyBullet's default
            (lit from above, which leaves a side view's faces at about 60 % brightness).
    """

    def __init__(self, num_objects, half_extent, eye, target, up, half_width, image_size,
                 table_half=(0.5, 0.5), table_rgb=(0.12, 0.12, 0.12), backdrop_y=None,
                 backdrop_rgb=(0.3, 0.3, 0.3), light_direction=None):
        with _quiet_stdout():
            self.client = bullet_client.BulletClient(connection_mode=p.DIRECT)
        _OPEN.add(self)
        self.image_size = int(image_size)
        self._light = ({} if light_direction is None
                       else {"lightDirection": [float(v) for v in light_direction]})
        c = self.client
        table = c.createVisualShape(p.GEOM_BOX, halfExtents=[table_half[0], table_half[1], 0.005],
                                    rgbaColor=[*table_rgb, 1.0])
        c.createMultiBody(baseMass=0, baseVisualShapeIndex=table, basePosition=[0, 0, -0.005])
        if backdrop_y is not None:
            wall = c.createVisualShape(p.GEOM_BOX,
                                       halfExtents=[table_half[0], 0.005, table_half[0]],
                                       rgbaColor=[*backdrop_rgb, 1.0])
            c.createMultiBody(baseMass=0, baseVisualShapeIndex=wall,
                              basePosition=[0, float(backdrop_y), table_half[0] - 0.05])
        self.bodies = []
        for _ in range(num_objects):
            vs = c.createVisualShape(p.GEOM_BOX, halfExtents=[half_extent] * 3,
                                     rgbaColor=[1, 1, 1, 1])
            self.bodies.append(c.createMultiBody(baseMass=0, baseVisualShapeIndex=vs,
                                                 basePosition=_HIDDEN))
        self._body_to_index = np.full(max(self.bodies) + 2, -1, dtype=np.int16)
        for i, b in enumerate(self.bodies):
            self._body_to_index[b] = i
        self.view = c.computeViewMatrix(list(eye), list(target), list(up))
        near, far = 0.1, 2.0
        w = float(half_width)
        # column-major orthographic projection (OpenGL convention)
        self.proj = [1 / w, 0, 0, 0, 0, 1 / w, 0, 0, 0, 0, -2 / (far - near), 0,
                     0, 0, -(far + near) / (far - near), 1]

    def set_colors(self, colors: np.ndarray) -> None:
        for b, rgb in zip(self.bodies, colors):
            self.client.changeVisualShape(b, -1, rgbaColor=[float(rgb[0]), float(rgb[1]), float(
                rgb[2]), 1.0])

    def render(self, positions: np.ndarray, visible: np.ndarray):
        """Place cube i at positions[i] (or hide it) and render: (rgb [H,W,3] uint8, seg [H,W]
        int16)."""
        c = self.client
        for b, pos, vis in zip(self.bodies, positions, visible):
            c.resetBasePositionAndOrientation(b, [float(v) for v in pos] if vis else _HIDDEN,
                                              [0, 0, 0, 1])
        s = self.image_size
        _, _, rgba, _, seg = c.getCameraImage(s, s, self.view, self.proj,
                                              renderer=p.ER_TINY_RENDERER, shadow=0, **self._light)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(s, s, 4)[:, :, :3].copy()
        seg = np.asarray(seg, dtype=np.int64).reshape(s, s)
        seg = np.where((seg >= 0) & (seg < len(self._body_to_index)),
                       self._body_to_index[np.clip(seg, 0, None)], -1)
        return rgb, seg.astype(np.int16)

    def close(self) -> None:
        """Disconnect from the physics server; a second call does nothing."""
        _OPEN.discard(self)
        if self.client._client < 0:  # closed already (BulletClient's own mark)
            return
        try:
            self.client.disconnect()
        except p.error:
            pass
