"""The slot-mask overlay: what each slot attends to, over the image it came from (numpy only).

Each pixel takes the colour (``ha_msgs_py.palette.PALETTE``, the planner's markers' too) of the
slot whose attention is largest on its token (tokens are ``t x t`` pixel squares,
``t = side / sqrt(N)``), blended half and half with the image, which is first enlarged ``scale``
times so that the indices are legible; each slot's index is written in white on black at the
centre of the pixels it wins (a slot that wins none gets no label). The perception node
publishes it on ``ha/perception/overlay`` (``overlay_period``), and the same centres
(:func:`slot_centres`) as image annotations of every camera frame.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from ha_msgs_py.palette import PALETTE

__all__ = ["slot_centres", "slot_overlay"]

# 3 x 5 digits, one string of rows per digit
_DIGITS = ("111101101101111", "010110010010111", "111001111100111", "111001111001111",
           "101101111001001", "111100111001111", "111100111101111", "111001001001001",
           "111101111101111", "111101111001111")
_GLYPHS = np.array([[c == "1" for c in d] for d in _DIGITS], bool).reshape(10, 5, 3)


def _enlarge(a: np.ndarray, sy: int, sx: int) -> np.ndarray:
    """[h, w, c] -> [h * sy, w * sx, c], each pixel a block."""
    return a.repeat(sy, 0).repeat(sx, 1)


@lru_cache(maxsize=256)
def _label_mask(text: str, px: int) -> np.ndarray:
    """The label box of ``text`` (digits): True where a font pixel is, one blank pixel around."""
    glyph = np.concatenate([np.pad(_GLYPHS[int(c)], ((0, 0), (0, 1))) for c in text], 1)[:, :-1]
    return np.kron(np.pad(glyph, 1), np.ones((px, px), bool)).astype(bool)


def _label(out: np.ndarray, text: str, cy: int, cx: int, px: int) -> None:
    """Write ``text`` (digits) centred at (cy, cx), each font pixel ``px`` image pixels."""
    mask = _label_mask(text, px)
    h, w = mask.shape
    if h > out.shape[0] or w > out.shape[1]:
        return  # no room for it
    y0 = min(max(cy - h // 2, 0), out.shape[0] - h)
    x0 = min(max(cx - w // 2, 0), out.shape[1] - w)
    box = out[y0:y0 + h, x0:x0 + w]
    box[...] = 0
    box[mask] = 255


def _winners(attn: np.ndarray, h: int, w: int) -> np.ndarray:
    """The slot whose attention is largest on each token: [g, g] for attention [K, N] over an
    image of h x w pixels (ValueError where the tokens do not tile it)."""
    n = attn.shape[1]
    grid = int(round(np.sqrt(n)))
    if grid * grid != n or h % grid or w % grid:
        raise ValueError(f"attention over {n} tokens does not tile a {h}x{w} image")
    return np.argmax(attn, axis=0).reshape(grid, grid)


def slot_centres(attn: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """(slots [P], centres [P, 2] as (x, y) pixels of an h x w image): the centre of the tokens
    each slot wins, for the P slots that win any (where the overlay writes their indices)."""
    attn = np.asarray(attn)
    winner = _winners(attn, h, w)
    grid, k = winner.shape[0], attn.shape[0]
    count = np.bincount(winner.ravel(), minlength=k)
    rows, cols = np.indices((grid, grid)).reshape(2, -1)
    cy = np.bincount(winner.ravel(), weights=rows, minlength=k)
    cx = np.bincount(winner.ravel(), weights=cols, minlength=k)
    slots = np.flatnonzero(count)
    centres = np.stack([(cx[slots] / count[slots] + 0.5) * (w / grid),
                        (cy[slots] / count[slots] + 0.5) * (h / grid)], -1)
    return slots, centres


def slot_overlay(image: np.ndarray, attn: np.ndarray, scale: int = 4) -> np.ndarray:
    """uint8 [H, W, 3] image and attention [K, N] over its tokens -> uint8 [sH, sW, 3]."""
    img = np.asarray(image, np.uint8)
    h, w = img.shape[:2]
    winner = _winners(np.asarray(attn), h, w)  # [g, g]
    grid = winner.shape[0]
    colour = _enlarge(PALETTE[winner % len(PALETTE)], h // grid, w // grid)  # [H, W, 3]
    out = _enlarge(((img.astype(np.uint16) + colour) // 2).astype(np.uint8), scale, scale)
    # each slot's label at the centre of its tokens, in output pixels
    px = max(1, scale // 2)
    for slot, (x, y) in zip(*slot_centres(attn, h, w), strict=True):
        _label(out, str(slot), int(y * scale), int(x * scale), px)
    return out
