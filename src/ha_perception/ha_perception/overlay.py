"""The slot-mask overlay: what each slot attends to, over the image it came from (numpy only).

Each pixel takes the colour (``ha_msgs_py.markers.PALETTE``, the planner's markers' too) of the
slot whose attention is largest on its token (tokens are ``t x t`` pixel squares,
``t = side / sqrt(N)``), blended half and half with the image, which is first enlarged ``scale``
times so that the indices are legible; each slot's index is written in white on black at the
centre of the pixels it wins (a slot that wins none gets no label). The perception node
publishes it on ``ha/perception/overlay`` (``overlay_period``).
"""
from __future__ import annotations

import numpy as np

from ha_msgs_py.markers import PALETTE

__all__ = ["slot_overlay"]

# 3 x 5 digits, one string of rows per digit
_DIGITS = ("111101101101111", "010110010010111", "111001111100111", "111001111001111",
           "101101111001001", "111100111001111", "111100111101111", "111001001001001",
           "111101111101111", "111101111001111")
_GLYPHS = np.array([[c == "1" for c in d] for d in _DIGITS], bool).reshape(10, 5, 3)


def _label(out: np.ndarray, text: str, cy: int, cx: int, px: int) -> None:
    """Write ``text`` (digits) centred at (cy, cx), each font pixel ``px`` image pixels."""
    glyph = np.concatenate([np.pad(_GLYPHS[int(c)], ((0, 0), (0, 1))) for c in text], 1)[:, :-1]
    mask = np.kron(np.pad(glyph, 1), np.ones((px, px), bool))
    h, w = mask.shape
    y0 = int(np.clip(cy - h // 2, 0, out.shape[0] - h))
    x0 = int(np.clip(cx - w // 2, 0, out.shape[1] - w))
    box = out[y0:y0 + h, x0:x0 + w]
    box[...] = 0
    box[mask] = 255


def slot_overlay(image: np.ndarray, attn: np.ndarray, scale: int = 4) -> np.ndarray:
    """uint8 [H, W, 3] image and attention [K, N] over its tokens -> uint8 [sH, sW, 3]."""
    img = np.asarray(image, np.uint8)
    attn = np.asarray(attn)
    h, w = img.shape[:2]
    k, n = attn.shape
    grid = int(round(np.sqrt(n)))
    if grid * grid != n or h % grid or w % grid:
        raise ValueError(f"attention over {n} tokens does not tile a {h}x{w} image")
    winner = np.argmax(attn, axis=0).reshape(grid, grid)  # [g, g]
    per_pixel = np.kron(winner, np.ones((h * scale // grid, w * scale // grid), np.int64))
    big = np.kron(img, np.ones((scale, scale, 1), np.uint8)) if scale > 1 else img.copy()
    colour = PALETTE[per_pixel % len(PALETTE)]
    out = ((big.astype(np.uint16) + colour) // 2).astype(np.uint8)
    px = max(1, scale // 2)
    for slot in range(k):
        ys, xs = np.nonzero(per_pixel == slot)
        if len(ys):
            _label(out, str(slot), int(ys.mean()), int(xs.mean()), px)
    return out
