"""Oracle entities: ground truth turned into ``Entities`` shaped like dSLATE's output.

The planner consumes learned slots and these through the same interface, so that the graph
and control (Alg. 1, Alg. 2) can be built and checked before perception exists.

Slot layout, for ``K = num_slots`` (default N + 1, one more than the objects, as the paper):
    slots 0..V-1   the visible objects, in object-index order
    slot V         the background (everything no object covers)
    slots V+1..K-1 empty (all-zero z, s and attn)

Fields:
    z    [K, 3 + MESH_CODE]  colour (RGB in [0, 1]) and a fixed unit code of the mesh id;
                             the background slot has z = -1 everywhere
    s    [K, D]              the env's ``oracle_state`` layout (:data:`STATE_LAYOUTS`):
                             ``"xy"`` [K, 2], the x-y position normalised to [-1, 1] over the
                             workspace (block-rearrange, tabletop-rearrange: an object's height
                             there is set by its mesh, not by where it is, so it is no state);
                             ``"xyz-level"`` [K, 4], the position in x, y and z and the stack
                             level / 4 (block-stack, where height is the state that matters)
    attn [K, (H/t)*(W/t)]    the fraction of each t x t pixel token the slot's object covers
                             (t = ``token_size``, 4 as in SLATE: a 64x64 image -> 16x16 tokens)

Shapes with a dataset batch: see :func:`dataset_entities` ([E, T, K, ...]).
"""
from __future__ import annotations

import numpy as np

from ha_msgs_py.entities import Entities
from ha_msgs_py.errors import UsageError

__all__ = ["MESH_CODE", "STATE_LAYOUTS", "mesh_code", "token_masks", "oracle_entities",
           "current_entities", "goal_entities", "dataset_entities"]

#: the oracle state layouts: name -> width of s
STATE_LAYOUTS = {"xy": 2, "xyz-level": 4}

MESH_CODE = 8
_MAX_MESHES = 256
_CODES = np.random.default_rng(1234).normal(size=(_MAX_MESHES, MESH_CODE))
_CODES /= np.linalg.norm(_CODES, axis=1, keepdims=True)


def mesh_code(mesh_ids: np.ndarray) -> np.ndarray:
    """A fixed unit vector per mesh id: [..., MESH_CODE] (scaled by 0.5 so colour and shape weigh
    alike)."""
    return 0.5 * _CODES[np.asarray(mesh_ids, dtype=np.int64) % _MAX_MESHES]


def token_masks(segmentation: np.ndarray, num_objects: int, token_size: int = 4) -> np.ndarray:
    """Per-object and background coverage of each token.

    Args:
        segmentation: [..., H, W] int, -1 for background, else the object index.
    Returns:
        [..., num_objects + 1, N] float32: rows 0..num_objects-1 the objects, the last row the
        background; N = (H / token_size) * (W / token_size).
    """
    seg = np.asarray(segmentation)
    *lead, h, w = seg.shape
    t = int(token_size)
    if h % t or w % t:
        raise UsageError(f"image {h}x{w} is not divisible by the token size {t}")
    ids = np.where(seg < 0, num_objects, seg).astype(np.int64)
    onehot = np.eye(num_objects + 1, dtype=np.float32)[ids]  # [..., H, W, N+1]
    grid = onehot.reshape(*lead, h // t, t, w // t, t, num_objects + 1).mean(axis=(-4, -2))
    return np.moveaxis(grid.reshape(*lead, (h // t) * (w // t), num_objects + 1), -1, -2)


def _state_width(state: str) -> int:
    if state not in STATE_LAYOUTS:
        raise UsageError(f"unknown oracle state {state!r}; choose one of "
                         f"{', '.join(STATE_LAYOUTS)}")
    return STATE_LAYOUTS[state]


def _state(positions, heights, low, high, state: str) -> np.ndarray:
    span = np.maximum(high - low, 1e-9)
    pos = 2.0 * (np.asarray(positions, np.float64) - low) / span - 1.0
    if _state_width(state) == 2:
        return pos[..., :2]
    return np.concatenate([pos, np.asarray(heights, np.float64)[..., None] / 4.0], axis=-1)


def oracle_entities(colors, mesh_ids, positions, heights, segmentation, visible, workspace_low,
                    workspace_high, num_slots: int | None = None, token_size: int = 4, *,
                    state: str) -> Entities:
    """Entities for one image. Arrays are indexed by object ([N, ...]); ``state`` names the
    layout of s (:data:`STATE_LAYOUTS`); see the module doc."""
    colors = np.asarray(colors, np.float32)
    n = len(colors)
    visible = np.asarray(visible, bool)
    k = n + 1 if num_slots is None else int(num_slots)
    vis = np.flatnonzero(visible)
    if k < len(vis) + 1:
        raise UsageError(f"{len(vis)} visible objects need at least {len(vis) + 1} slots, got {k}")
    masks = token_masks(segmentation, n, token_size)  # [N+1, tokens]
    dz, ds = 3 + MESH_CODE, _state_width(state)
    z = np.zeros((k, dz), np.float32)
    s = np.zeros((k, ds), np.float32)
    attn = np.zeros((k, masks.shape[-1]), np.float32)
    v = len(vis)
    z[:v, :3] = colors[vis]
    z[:v, 3:] = mesh_code(np.asarray(mesh_ids)[vis])
    s[:v] = _state(np.asarray(positions)[vis], np.asarray(heights)[vis], workspace_low,
                   workspace_high, state)
    attn[:v] = masks[vis]
    z[v] = -1.0
    attn[v] = masks[n]
    return Entities(z, s, attn)


def current_entities(info: dict, num_slots: int | None = None, token_size: int = 4) -> Entities:
    """Entities of the current image from an env's ``info`` (s in its ``oracle_state`` layout)."""
    n = len(info["colors"])
    return oracle_entities(info["colors"], info["mesh_ids"], info["positions"], info["heights"],
                           info["segmentation"], np.ones(n, bool), info["workspace_low"],
                           info["workspace_high"], num_slots, token_size,
                           state=info["oracle_state"])


def goal_entities(info: dict, num_slots: int | None = None, token_size: int = 4) -> Entities:
    """Entities of the goal image: only the constrained objects are in it (partial setting)."""
    return oracle_entities(info["colors"], info["mesh_ids"], info["goal_positions"],
                           info["goal_heights"],
                           info["goal_segmentation"], np.asarray(info["constrained"], bool),
                           info["workspace_low"], info["workspace_high"], num_slots, token_size,
                           state=info["oracle_state"])


def dataset_entities(arrays: dict, workspace_low, workspace_high, num_slots: int | None = None,
                     token_size: int = 4, *, state: str) -> Entities:
    """Vectorised oracle entities for dataset videos (every object visible).

    Args:
        arrays: ``colors [E, N, 3]``, ``mesh_ids [E, N]``, ``positions [E, T, N, 3]``,
            ``heights [E, T, N]``, ``segmentation [E, T, H, W]`` (as ``OfflineDataset.load``).
        state: the layout of s (:data:`STATE_LAYOUTS`; an env's ``oracle_state``).
    Returns:
        Entities with z [E, T, K, Dz], s [E, T, K, D], attn [E, T, K, tokens].
    """
    colors = np.asarray(arrays["colors"], np.float32)
    e, n = colors.shape[:2]
    t = arrays["positions"].shape[1]
    k = n + 1 if num_slots is None else int(num_slots)
    if k < n + 1:
        raise UsageError(f"{n} objects need at least {n + 1} slots, got {k}")
    seg = arrays["segmentation"]
    h, w = seg.shape[-2:]
    z = np.zeros((e, t, k, 3 + MESH_CODE), np.float32)
    s = np.zeros((e, t, k, _state_width(state)), np.float32)
    attn = np.zeros((e, t, k, (h // token_size) * (w // token_size)), np.float32)
    for lo in range(0, e, 128):  # chunks bound the one-hot's memory
        attn[lo:lo + 128, :, : n + 1] = token_masks(seg[lo:lo + 128], n, token_size)
    z[:, :, :n, :3] = colors[:, None]
    z[:, :, :n, 3:] = mesh_code(arrays["mesh_ids"])[:, None]
    z[:, :, n] = -1.0
    s[:, :, :n] = _state(arrays["positions"], arrays["heights"], np.asarray(workspace_low),
                         np.asarray(workspace_high), state)
    return Entities(z, s, attn)
