"""Entities: the one data type that flows from perception (or the oracle) to the planner.

An entity (a slot) is h^k = (z^k, s^k): its identity z, which no action changes, and its
state s, which actions change (paper §2.1). Each entity also carries attn^k, the attention
mask over the token grid that slot k claims (Appendix B.2: for the block tasks attn is the
state representation the graph clusters).

Shapes (any number of leading batch dimensions ``...`` is allowed):
    K   slots
    Dz  identity width
    Ds  state width
    N   tokens (the flattened token grid, e.g. 16x16 = 256 for a 64x64 image)

    z:    [..., K, Dz] float32
    s:    [..., K, Ds] float32
    attn: [..., K, N]  float32, each token's mass summed over slots is at most 1

Numpy only: this module is shared by the oracle (ha_sim_bridge), dSLATE (ha_perception),
the planner and the message codecs, so it may import nothing heavier.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import HAError

__all__ = ["Entities", "EntitiesError", "MIN_TOKENS", "BACKGROUND", "object_slots"]

#: attention mass (tokens) below which a slot is empty; small, since the smallest objects (tabletop
#: at 64x64) cover less than a token
MIN_TOKENS = 0.1
#: share of the image above which a slot's attention is the background's, not an object's
BACKGROUND = 0.5


class EntitiesError(HAError, ValueError):
    """Entity arrays are malformed (shapes disagree, values not finite)."""


@dataclass(frozen=True)
class Entities:
    """A set of K entities h^k = (z^k, s^k) with their attention masks (see module doc)."""

    z: np.ndarray
    s: np.ndarray
    attn: np.ndarray

    def __post_init__(self) -> None:
        z = np.asarray(self.z, dtype=np.float32)
        s = np.asarray(self.s, dtype=np.float32)
        attn = np.asarray(self.attn, dtype=np.float32)
        if z.ndim < 2 or s.ndim < 2 or attn.ndim < 2:
            raise EntitiesError(
                f"z, s and attn need at least [K, D] dims, got {z.shape}, {s.shape}, {attn.shape}"
            )
        if not (z.shape[:-1] == s.shape[:-1] == attn.shape[:-1]):
            raise EntitiesError(
                "z, s and attn must agree on [..., K]: "
                f"got {z.shape}, {s.shape}, {attn.shape}"
            )
        for name, arr in (("z", z), ("s", s), ("attn", attn)):
            if not np.all(np.isfinite(arr)):
                raise EntitiesError(f"entity field {name} holds non-finite values")
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "attn", attn)

    # ---- shape helpers -------------------------------------------------------------------
    @property
    def num_slots(self) -> int:
        """K."""
        return int(self.z.shape[-2])

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.z.shape[:-2])

    def __getitem__(self, index) -> "Entities":
        """Index the batch dimensions (never the slot axis)."""
        if not self.batch_shape:
            raise EntitiesError("unbatched Entities cannot be indexed; use permute() for slots")
        return Entities(self.z[index], self.s[index], self.attn[index])

    def centroids(self) -> np.ndarray:
        """[..., K, 2] float32: each slot's attention-mask centroid on its G x G token grid
        (N = G * G) in [-1, 1] over the image (x to the right, y up): where to draw a slot. 0 for
        a slot with no mass, or when N is no square."""
        attn = np.asarray(self.attn, np.float64)
        g = math.isqrt(attn.shape[-1])
        out = np.zeros(attn.shape[:-1] + (2,), np.float32)
        if g * g != attn.shape[-1]:
            return out
        grid = attn.reshape(attn.shape[:-1] + (g, g))
        mass = attn.sum(-1)
        centres = (np.arange(g) + 0.5) / g * 2.0 - 1.0
        safe = np.where(mass > 0, mass, 1.0)
        out[..., 0] = np.where(mass > 0, (grid.sum(-2) * centres).sum(-1) / safe, 0.0)
        out[..., 1] = np.where(mass > 0, -(grid.sum(-1) * centres).sum(-1) / safe, 0.0)
        return out

    def state(self, representation: str) -> np.ndarray:
        """The state the graph uses: ``"s"`` -> s [..., K, Ds], ``"attn"`` -> attn [..., K, N]."""
        if representation == "s":
            return self.s
        if representation == "attn":
            return self.attn
        raise EntitiesError(f"unknown state representation {representation!r} (use 's' or 'attn')")

    def permute(self, perm: np.ndarray) -> "Entities":
        """Reorder the slots of an unbatched set: slot k of the result is slot perm[k]."""
        perm = np.asarray(perm, dtype=np.int64)
        return Entities(self.z[..., perm, :], self.s[..., perm, :], self.attn[..., perm, :])

    def mass(self) -> np.ndarray:
        """Attention mass per slot, in tokens: [..., K]."""
        return self.attn.sum(axis=-1)

    def present(self, min_tokens: float = MIN_TOKENS) -> np.ndarray:
        """Which slots hold something: attention mass of at least ``min_tokens`` tokens
        (:data:`MIN_TOKENS`). [..., K] bool.

        An empty slot (nothing left to explain, or a partial goal's unconstrained object that the
        goal image does not show) claims almost no tokens.
        """
        return self.mass() >= float(min_tokens)

    def holds_object(self, min_tokens: float = MIN_TOKENS,
                     background: float = BACKGROUND) -> np.ndarray:
        """[..., K] bool: the slots that stand for an object (:func:`object_slots`)."""
        return object_slots(self.attn, min_tokens, background)

    @staticmethod
    def stack(items: list["Entities"]) -> "Entities":
        """Stack unbatched (or equally batched) sets along a new leading axis."""
        if not items:
            raise EntitiesError("cannot stack an empty list of Entities")
        return Entities(
            np.stack([e.z for e in items]),
            np.stack([e.s for e in items]),
            np.stack([e.attn for e in items]),
        )


def object_slots(attn: np.ndarray, min_tokens: float = MIN_TOKENS,
                 background: float = BACKGROUND) -> np.ndarray:
    """attn [..., K, N] -> [..., K] bool: slots that hold an object, present (attention mass of at
    least ``min_tokens`` tokens) and not the background (at most ``background`` of the N tokens).

    The one rule for which slots are entities to plan on and draw: the graph's context entities
    (Alg. 1), Alg. 2's constraints and current entities, the planner's markers.
    """
    mass = attn.sum(axis=-1)
    return (mass >= float(min_tokens)) & (mass <= float(background) * attn.shape[-1])
