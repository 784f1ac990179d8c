"""Pictures of slot masks: the image, its argmax segmentation overlay, and one panel per slot."""
from __future__ import annotations

import numpy as np

from ha_msgs_py.errors import UsageError

from .metrics import upsample_masks

__all__ = ["mask_panel", "slot_colors"]


def slot_colors(k: int) -> np.ndarray:
    """K distinct RGB colours in [0, 255]: [K, 3] uint8 (evenly spaced hues)."""
    import colorsys

    return np.array([[int(255 * c) for c in colorsys.hsv_to_rgb(i / max(k, 1), 0.85, 0.95)]
                     for i in range(k)], dtype=np.uint8)


def mask_panel(image: np.ndarray, attn: np.ndarray, scale: int = 4) -> np.ndarray:
    """image [H, W, 3] uint8 and attn [K, N] -> [H*s, (K + 2) * W*s, 3] uint8.

    Panels: the image, the image tinted by each pixel's argmax slot, then each slot's mask
    (its colour times the mask over a dark background, the image faint beneath).
    """
    h, w = image.shape[:2]
    k = attn.shape[0]
    masks = upsample_masks(attn[None], h)[0]  # [K, H, H]
    if w != h:
        raise UsageError(f"square images only, got {h}x{w}")
    colors = slot_colors(k).astype(np.float32)
    img = image.astype(np.float32)
    overlay = 0.45 * img + 0.55 * colors[masks.argmax(0)]
    panels = [img, overlay]
    for i in range(k):
        m = masks[i][..., None]
        panels.append(0.25 * img * (1 - m) + m * (0.5 * img + 0.5 * colors[i]))
    out = np.concatenate(panels, axis=1).clip(0, 255).astype(np.uint8)
    return out.repeat(scale, 0).repeat(scale, 1)
