"""Held-out evaluation of a dSLATE model against ground truth (FG-ARI, isolate, align).

Shapes: E videos, T frames, K slots, N tokens, H x W pixels, O objects, Dz identity width.
Every encode goes through :meth:`ha_perception.api.Perception.encode`, so what is scored is what
control runs; the filter runs with ``iterations`` slot-attention steps (default: the checkpoint's
``infer_iterations``, 7 when building the buffer, App. B.2).
"""
from __future__ import annotations

import numpy as np

from ..api import Perception
from ..metrics import align_accuracy, cover_slots, fg_ari, isolate_accuracy, upsample_masks
from .videos import VideoSet

__all__ = ["evaluate", "run_filter", "align_on_tasks"]


def run_filter(perception: Perception, images: np.ndarray, actions: np.ndarray | None,
               num_slots: int, iterations: int | None, seed: int = 0,
               batch: int = 32) -> dict[str, np.ndarray]:
    """Eq. 1 over videos images [E, T, H, W, 3] (actions [E, T-1, 6]), ``batch`` videos per
    :meth:`~ha_perception.api.Perception.encode` -> {"slots" [E, T, K, D], "attn" [E, T, K, N]}.

    Each call's initial slots come from a generator seeded with ``seed``, so results are
    reproducible.
    """
    slots, attn = [], []
    for lo in range(0, len(images), batch):
        a = None if actions is None else actions[lo:lo + batch]
        ent = perception.encode(images[lo:lo + batch], a, num_slots, iterations, seed)
        slots.append(np.concatenate([ent.z, ent.s], -1))
        attn.append(ent.attn)
    return {"slots": np.concatenate(slots), "attn": np.concatenate(attn)}


def _token_coverage(segmentation: np.ndarray, num_objects: int, grid: int) -> np.ndarray:
    """Fraction of each token covered by each object and (last row) the background.

    segmentation [..., H, W] -> [..., O + 1, N].
    """
    from ha_sim_bridge.oracle import token_masks

    token = segmentation.shape[-1] // grid
    return token_masks(segmentation, num_objects, token)


def evaluate(perception: Perception, videos: VideoSet, num_slots: int | None = None,
             iterations: int | None = None, seed: int = 0) -> dict[str, float]:
    """FG-ARI of the slot masks, isolate accuracy (attn and s states) and align accuracy of
    ``perception`` (its model in eval mode, as :class:`~ha_perception.api.Perception` keeps it).

    ``fg_ari`` is the standard score: attn upsampled bilinearly to the camera's pixels against
    the pixel segmentation. ``fg_ari_tok`` compares attn with the segmentation at attn's own
    resolution, the token grid, each token labelled by the object or background covering most
    of it (a tie goes to the object): a token half covered by an object then counts as object,
    however a model splits it.
    """
    k = videos.num_objects + 1 if num_slots is None else int(num_slots)
    a = videos.arrays
    out = run_filter(perception, a["images"], a["actions"], k, iterations, seed)
    # [E, T, O + 1, N]
    cover = _token_coverage(a["segmentation"], videos.num_objects, perception.grid)
    metrics = _segmentation(out["attn"], a["segmentation"], cover)
    metrics.update(_isolate(out, cover[:, :, :-1], a["moved"].astype(np.int64),
                            perception.z_dim))
    # align: the first and last frames encoded independently, as current and goal images,
    # scored on the objects that moved in between
    t, size = a["images"].shape[1], a["images"].shape[2]
    pair = run_filter(perception, a["images"][:, [0, t - 1]].reshape(-1, 1, size, size, 3), None,
                      k, iterations, seed + 1)
    moved = np.zeros((len(a["moved"]), videos.num_objects), dtype=bool)
    for e, m in zip(*np.nonzero(a["moved"] >= 0)):
        moved[e, a["moved"][e, m]] = True
    metrics["align"] = _align(pair, cover[:, [0, t - 1], :-1], perception.z_dim, moved)
    return metrics


def _segmentation(attn: np.ndarray, seg: np.ndarray, cover: np.ndarray) -> dict[str, float]:
    """FG-ARI at pixel resolution and at token resolution (see :func:`evaluate`)."""
    e, t, k, n = attn.shape
    g, size = int(round(n ** 0.5)), seg.shape[-1]
    flat = attn.reshape(e * t, k, n)
    px = fg_ari(seg.reshape(e * t, size, size), upsample_masks(flat, size))
    label = cover.argmax(2)  # [E, T, N]: the object (or background, index O) covering most
    token_seg = np.where(label == cover.shape[2] - 1, -1, label).reshape(e * t, g, g)
    tok = fg_ari(token_seg, flat.reshape(e * t, k, g, g))
    return {"fg_ari": float(np.nanmean(px)), "fg_ari_tok": float(np.nanmean(tok))}


def _isolate(out: dict[str, np.ndarray], objects: np.ndarray, moved: np.ndarray,
             z_dim: int) -> dict[str, float]:
    """Isolate accuracy with attn and with s as the state (Table 6 cosine distance).

    objects [E, T, O, N] token coverage; moved [E, T-1] (-1: nothing moved).
    """
    attn, s = out["attn"], out["slots"][..., z_dim:]  # [E, T, K, N], [E, T, K, Ds]
    e, t, k, n = attn.shape
    slot_of = cover_slots(attn.reshape(e * t, k,
                                       n), objects.reshape(e * t, -1, n)).reshape(e, t, -1)
    ei, ti = np.nonzero(moved >= 0)
    target = slot_of[ei, ti, moved[ei, ti]]
    return {"isolate": isolate_accuracy(attn[ei, ti], attn[ei, ti + 1], target),
            "isolate_s": isolate_accuracy(s[ei, ti], s[ei, ti + 1], target)}


def _align(pair: dict[str, np.ndarray], objects: np.ndarray, z_dim: int,
           scored: np.ndarray) -> float:
    """Align (Alg. 2) two independently encoded frames per video; objects [E, 2, O, N], scored [E,
    O]."""
    e = objects.shape[0]
    k = pair["slots"].shape[2]
    z = pair["slots"][:, 0, :, :z_dim].reshape(e, 2, k, -1)
    attn = pair["attn"][:, 0].reshape(e, 2, k, -1)
    ca, cb = cover_slots(attn[:, 0], objects[:, 0]), cover_slots(attn[:, 1], objects[:, 1])
    return align_accuracy(z[:, 0], z[:, 1], ca, cb, scored)


def align_on_tasks(perception: Perception, env_name: str, num_objects: int, tasks: int = 100,
                   seed: int = 0, iterations: int | None = None) -> dict[str, float]:
    """Alg. 2's align on evaluation tasks: the current and the goal image of ``tasks`` env resets.

    In every task each object stands somewhere else in the goal image (block-rearrange puts the
    goals on other cells), so this scores what control needs: Hungarian matching on z
    (Euclidean) between the two independently encoded images, K = objects + 1, with the slot
    owning each object taken from the ground-truth segmentation (for scoring only). Also returns
    FG-ARI of both images.
    """
    from ha_sim_bridge.envs import make_env

    env = make_env(env_name, num_objects=num_objects)
    try:
        images, segs = [], []
        for i in range(tasks):
            obs, info = env.reset(seed=seed * 100_003 + i)
            images.append(np.stack([obs["image"], obs["goal"]]))
            segs.append(np.stack([info["segmentation"], info["goal_segmentation"]]))
    finally:
        env.close()
    images, segs = np.stack(images), np.stack(segs)  # [E, 2, H, W, 3], [E, 2, H, W]
    k, size = num_objects + 1, images.shape[2]
    out = run_filter(perception, images.reshape(-1, 1, size, size, 3), None, k, iterations, seed)
    attn = out["attn"][:, 0].reshape(len(images), 2, k, -1)
    z = out["slots"][:, 0, :, :perception.z_dim].reshape(len(images), 2, k, -1)
    cover = _token_coverage(segs, num_objects, perception.grid)[:, :, :-1]  # [E, 2, O, N]
    cur, goal = cover_slots(attn[:, 0], cover[:, 0]), cover_slots(attn[:, 1], cover[:, 1])
    px = fg_ari(segs.reshape(-1, size, size),
                upsample_masks(attn.reshape(-1, k, attn.shape[-1]), size))
    return {"align": align_accuracy(z[:, 0], z[:, 1], cur, goal), "fg_ari": float(np.nanmean(px)),
            "tasks": int(tasks), "objects": int(num_objects)}
