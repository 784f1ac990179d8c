"""Quality metrics of dSLATE against the simulator's ground truth (numpy only).

Shapes:
    B   images (or transitions)
    K   slots, N tokens (G x G grid), H x W pixels
    O   objects in the scene

* :func:`fg_ari`: foreground adjusted Rand index of the slot masks vs the segmentation
  (pixels of the background are left out, the standard object-discovery score).
* :func:`isolate_accuracy`: Alg. 1's isolate, k = argmax_k d(state_t^k, state_{t+1}^k) with the
  cosine distance of Table 6, must pick the slot that covers the object the action moved.
* :func:`align_accuracy`: Alg. 2's align, Hungarian matching on z between two images of the
  same objects with the Euclidean cost of ``ha_planner.control.align``, must pair the slots that
  cover the same object.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from ha_msgs_py.errors import UsageError

__all__ = ["fg_ari", "upsample_masks", "cover_slots", "isolate_accuracy", "align_accuracy",
           "cosine_distance"]


def upsample_masks(attn: np.ndarray, size: int) -> np.ndarray:
    """Token masks attn [B, K, N] (N = G*G) -> pixel masks [B, K, size, size], bilinear."""
    b, k, n = attn.shape
    g = int(round(n ** 0.5))
    if g * g != n:
        raise UsageError(f"{n} tokens do not form a square grid")
    grid = attn.reshape(b, k, g, g).astype(np.float32)
    # separable linear interpolation at pixel centres (align_corners=False)
    coords = (np.arange(size) + 0.5) * g / size - 0.5
    lo = np.clip(np.floor(coords).astype(int), 0, g - 1)
    hi = np.clip(lo + 1, 0, g - 1)
    frac = np.clip(coords - lo, 0.0, 1.0).astype(np.float32)
    rows = grid[:, :, lo] * (1 - frac)[:, None] + grid[:, :, hi] * frac[:, None]
    return rows[..., lo] * (1 - frac) + rows[..., hi] * frac


def _ari(true: np.ndarray, pred: np.ndarray) -> float:
    """Adjusted Rand index of two flat integer labellings."""
    if true.size < 2:
        return 1.0
    _, t = np.unique(true, return_inverse=True)
    _, p = np.unique(pred, return_inverse=True)
    table = np.zeros((t.max() + 1, p.max() + 1), np.float64)
    np.add.at(table, (t, p), 1.0)
    comb = lambda x: x * (x - 1) / 2.0  # noqa: E731
    index = comb(table).sum()
    a, b = comb(table.sum(1)).sum(), comb(table.sum(0)).sum()
    expected = a * b / comb(float(true.size))
    max_index = 0.5 * (a + b)
    if max_index == expected:  # both partitions trivial (one cluster each, or all singletons)
        return 1.0
    return float((index - expected) / (max_index - expected))


def fg_ari(segmentation: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """FG-ARI per image: segmentation [B, H, W] (-1 background), masks [B, K, H, W] -> [B].

    Images without foreground pixels are scored NaN (nothing to segment).
    """
    pred = masks.argmax(axis=1)
    out = np.full(len(segmentation), np.nan)
    for i, (seg, lab) in enumerate(zip(segmentation, pred)):
        fg = seg >= 0
        if fg.any():
            out[i] = _ari(seg[fg], lab[fg])
    return out


def cover_slots(attn: np.ndarray, object_masks: np.ndarray) -> np.ndarray:
    """Which slot covers each object: attn [B, K, N], object token masks [B, O, N] -> [B, O] int.

    The slot with the largest attention mass on the object's tokens (coverage-weighted).
    """
    mass = np.einsum("bkn,bon->bok", attn, object_masks)
    return mass.argmax(axis=-1)


def cosine_distance(a: np.ndarray, b: np.ndarray, eps: float = 1e-8) -> np.ndarray:
    """1 - cos(a, b) over the last axis."""
    num = (a * b).sum(-1)
    den = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + eps
    return 1.0 - num / den


def isolate_accuracy(state_t: np.ndarray, state_t1: np.ndarray, moved_cover: np.ndarray) -> float:
    """Fraction of transitions where argmax_k d_cos(state_t^k, state_{t+1}^k) == moved_cover.

    state_t, state_t1: [B, K, D] (attn or s); moved_cover: [B] the slot covering the moved object.
    """
    if len(moved_cover) == 0:
        return float("nan")
    k = cosine_distance(state_t, state_t1).argmax(axis=-1)
    return float((k == moved_cover).mean())


def align_accuracy(z_cur: np.ndarray, z_goal: np.ndarray, cover_cur: np.ndarray,
                   cover_goal: np.ndarray, scored: np.ndarray | None = None) -> float:
    """Fraction of goal objects that align pairs with the current slot covering the same object.

    z_cur, z_goal: [B, K, Dz] of two images of the same objects; cover_cur, cover_goal: [B, O]
    the slot covering each object in each image; ``scored`` [B, O] bool (default all) picks the
    objects that count (e.g. those that moved between the images). The cost is Alg. 2's:
    Hungarian matching on Euclidean distances between z (``ha_planner.control.align``). An object
    counts as aligned only if its current slot covers no other object (two objects in one slot
    cannot both be aligned).
    """
    hits = total = 0
    if scored is None:
        scored = np.ones(cover_cur.shape, dtype=bool)
    for zc, zg, cc, cg, sc in zip(z_cur, z_goal, cover_cur, cover_goal, scored):
        rows, cols = linear_sum_assignment(np.linalg.norm(zg[:, None] - zc[None], axis=-1))
        match = np.empty(len(zg), dtype=int)
        match[rows] = cols  # goal slot -> current slot
        counts = np.bincount(cc, minlength=len(zc))
        ok = (match[cg] == cc) & (counts[cc] == 1)
        hits += int(ok[sc].sum())
        total += int(sc.sum())
    return float(hits / total) if total else float("nan")
