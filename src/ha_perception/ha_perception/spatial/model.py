"""Spatial slots, the ``cpu`` preset's filter: the paper's filter (Eq. 1: slot attention,
h = (z, s) with z copied, the transformer dynamics predicting s from the action) with slots
seeded at foreground blobs (:mod:`.attention`) and the slot-relative decoder
(:mod:`.decoder`), which reconstructs the frame through slot attention's own masks.

Shapes as in :mod:`ha_perception.core.slot_filter`; z is the slot vector (Dz), s = (p, 1 - p)
its position (Ds = 4).

The frames enter with their difference from the background (the training frames' median,
:meth:`SpatialSlots.set_background`), and the features carry no position, so z cannot say
where an object is. The last slot is the background slot.

Losses (no ground truth): the reconstruction of every filtered frame, the consistency term
Σ_d (h_{t+1} − ĥ_{t+1})² (``weights.consistency``), and two terms from independent encodings of
the frames, each from its own foreground seeds: ``track`` (``weights.track``) trains the
dynamics' ŝ_{t+1} toward the position of the slot of frame t+1 that attention overlap pairs with
slot k of frame t, and ``identity`` (``weights.identity`` > 0) an InfoNCE of z across those
pairs (:mod:`.objectives`).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable

import torch

from ha_msgs_py.errors import UsageError

from ..core.dynamics import Dynamics
from ..core.slot_filter import LossWeights, SlotFilter, consistency_loss, input_mlp
from .attention import FIXED, INFER, SpatialSlotAttention, position_to_state, state_to_position
from .config import SpatialSlotsConfig
from .decoder import RelativeDecoder
from .encoder import ConvEncoder
from .objectives import identity_nce, pair_slots, track_loss
from .seeds import empty_slots, estimate_background, foreground, snap_to_seeds

__all__ = ["InferencePath", "SpatialSlots"]


@dataclass(frozen=True)
class InferencePath:
    """What runs the two tensor stages of an inference encode of spatial slots
    (:meth:`SpatialSlots.inference_path`; :class:`ha_perception.api.Encoder` may compile both).

    ``features``: frames and their difference from the background [M, 6, S, S] -> conv features
    [M, N, E]; ``refine``: slot attention's refinement, ``refine(inputs, fg, u, p, sigma,
    iterations)`` as :meth:`.attention.SpatialSlotAttention.refine` on one of its inference paths.
    """

    features: Callable[[torch.Tensor], torch.Tensor]
    refine: Callable[..., tuple]


class SpatialSlots(SlotFilter):
    """dSLATE with spatial slots: seeded at foreground blobs, each with a position and a spread."""

    def __init__(self, cfg: SpatialSlotsConfig) -> None:
        super().__init__()
        self.cfg = cfg
        e, sc = cfg.token_dim, cfg.slots
        # the frame and its difference from the background
        self.conv = ConvEncoder(cfg, channels=6)
        self.input_mlp = input_mlp(e)
        self.slot_attention = SpatialSlotAttention(sc, e, cfg.grid, cfg.spatial)
        self.decoder = RelativeDecoder(sc.z_dim, cfg.decoder.hidden, cfg.decoder.layers, cfg.grid,
                                       cfg.patch)
        # the empty scene at the model's input size, from the training data (set_background)
        self.register_buffer("background", torch.zeros(3, cfg.image_size, cfg.image_size))
        self.dynamics = Dynamics(cfg.dynamics, sc.z_dim, sc.s_dim)

    @torch.no_grad()
    def set_background(self, frames: torch.Tensor) -> None:
        """The background from uint8 training frames [F, H, W, 3] (their per-pixel median)."""
        self.background.copy_(estimate_background(self.prepare(frames.to(self.device))))

    def inference_path(self, fixed_shapes: bool = False) -> InferencePath:
        """The inference arithmetic of an encode: the convs channels-last and the ``infer``
        refinement, or with ``fixed_shapes`` the ``fixed`` one (shapes set by the input's alone,
        as ``torch.compile`` needs them)."""
        path = FIXED if fixed_shapes else INFER
        return InferencePath(self.conv.channels_last,
                             functools.partial(self.slot_attention.refine, path=path))

    @property
    def identity_extra(self) -> int:
        """Width of what :meth:`identity_features` appends to z outside training (0: none)."""
        sp = self.cfg.spatial
        return 3 * (sp.align_colour > 0) + (sp.align_area > 0)

    @torch.no_grad()
    def identity_features(self, images: torch.Tensor, attn: torch.Tensor) -> torch.Tensor:
        """What z is extended by outside training: uint8 images [B, T, H, W, 3] and their slots'
        attention [B, T, K, N] -> [B, T, K, :attr:`identity_extra`].

        Over the foreground pixels (as the seeds see them) each slot attends to, its mean colour
        times ``spatial.align_colour`` and the log of 1 + their number times
        ``spatial.align_area``; a slot that holds no foreground reads colour 0.
        """
        sp, patch = self.cfg.spatial, self.cfg.patch
        b, t = images.shape[:2]
        x = self.prepare(images.to(self.device)).flatten(0, 1)  # [M, 3, S, S]
        fg = ((x - self.background).abs().sum(1, keepdim=True) > sp.fg_threshold).float()
        pool = (lambda v: torch.nn.functional.avg_pool2d(v, patch) * patch ** 2) if patch > 1 \
            else (lambda v: v)
        pixels = pool(fg).flatten(1)  # foreground pixels per token [M, N]
        colour = pool(x * fg).flatten(2)  # their summed colour [M, 3, N]
        a = attn.flatten(0, 1).float()  # [M, K, N]
        held = torch.einsum("mkn,mn->mk", a, pixels)
        parts = []
        if sp.align_colour > 0:
            mean = torch.einsum("mkn,mcn->mkc", a, colour) / held.clamp_min(1e-6)[..., None]
            parts.append(sp.align_colour * mean)
        if sp.align_area > 0:
            parts.append(sp.align_area * torch.log1p(held)[..., None])
        out = torch.cat(parts, -1) if parts else a.new_zeros(a.shape[:2] + (0,))
        return out.unflatten(0, (b, t))

    def observe(self, x: torch.Tensor, step: int = 0,
                path: InferencePath | None = None) -> dict[str, torch.Tensor]:
        """Frames x [M, 3, S, S] -> {"target" x, "inputs" [M, N, E], "fg" [M, N]}; ``step`` unused.

        ``fg`` is each token's foreground, where the slots are seeded. ``path``: the inference
        arithmetic's conv (None: the training layout).
        """
        bg = self.background
        features = self.conv if path is None else path.features
        inputs = features(torch.cat([x, x - bg], 1))
        fg = foreground(x, bg, self.cfg.spatial.fg_threshold, self.cfg.patch)
        return {"target": x, "inputs": self.input_mlp(inputs), "fg": fg}

    def run_filter(self, inputs: torch.Tensor, actions: torch.Tensor | None, num_slots: int,
                   iterations: int | None, generator: torch.Generator | None,
                   fg: torch.Tensor | None,
                   path: InferencePath | None = None) -> dict[str, torch.Tensor]:
        """Eq. 1 from frame 0's foreground seeds; also returns "sigma" [B, T, K]. ``path``: the
        inference arithmetic's refinement (None: the training loop)."""
        if fg is None:
            raise UsageError("spatial slots need the foreground of the frames (observe()['fg'])")
        if num_slots < 2:
            raise UsageError(f"spatial slots need K >= 2 (objects + the background slot), "
                             f"got {num_slots}")
        sa = self.slot_attention
        refine = sa.refine if path is None else path.refine
        first = refine(inputs[:, 0], fg[:, 0], *sa.initial_state(fg[:, 0], num_slots, generator),
                       iterations)
        return self.filter_from(inputs, fg, actions, first, iterations, refine)

    def filter_from(self, inputs: torch.Tensor, fg: torch.Tensor, actions: torch.Tensor | None,
                    first: tuple, iterations: int | None = None,
                    refine: Callable[..., tuple] | None = None) -> dict[str, torch.Tensor]:
        """Eq. 1 over inputs [B, T, N, E] from frame 0's posterior ``first`` = (u, p, sigma, attn),
        each later frame refined by ``refine`` (default: the training loop of
        ``slot_attention.refine``).

        The prior of frame t+1 copies z (and the spread) and takes the position from the
        dynamics' ŝ_{t+1}; the background slot keeps its (unused) position. With
        ``spatial.infer_reseed``, outside training, that position then moves onto the nearest
        free blob seed of frame t+1 (:func:`.seeds.snap_to_seeds`).
        """
        t, dz = inputs.shape[1], self.cfg.slots.z_dim
        refine = refine or self.slot_attention.refine
        u, p, sigma, attn = first
        slots, attns, priors, sigmas = [], [], [], []
        for i in range(t):
            if i > 0:
                u, p, sigma, attn = refine(inputs[:, i], fg[:, i], u, p, sigma, iterations)
            h = torch.cat([u, position_to_state(p)], -1)
            slots.append(h)
            attns.append(attn)
            sigmas.append(sigma)
            if i + 1 < t:
                prior = self.dynamics(h, actions[:, i])
                priors.append(prior)
                moved = state_to_position(prior[..., dz:])
                # the background slot has no position, and an empty slot stays off the image
                fixed = empty_slots(sigma)
                fixed[:, -1] = True
                u, p = prior[..., :dz], torch.where(fixed[..., None], p, moved)
                if self.cfg.spatial.infer_reseed and not self.training:
                    sa = self.slot_attention
                    _, seed_p, seed_sigma = sa.initial_state(fg[:, i + 1], p.shape[1])
                    # the object seeds only (the last is the background slot's)
                    p, sigma = snap_to_seeds(p, sigma, ~fixed, seed_p[:, :-1],
                                             seed_sigma[:, :-1])
        return self.stack(slots, attns, priors, sigma=sigmas)

    def losses(self, images: torch.Tensor, actions: torch.Tensor, step: int, *,
               weights: LossWeights = LossWeights(),
               independent: bool = False) -> dict[str, torch.Tensor]:
        """images uint8 [B, T, H, W, 3], actions [B, T-1, A] -> named scalar losses with "total".

        "recon" only, of the independent encodings, with ``independent`` or one frame;
        otherwise "recon" of the filtered frames, "consistency", "track" and, where
        ``weights.identity`` > 0, "identity".
        """
        b, t = images.shape[:2]
        k, dz = self.cfg.slots.num_slots, self.cfg.slots.z_dim
        x = self.prepare(images).flatten(0, 1)  # [M, 3, S, S]
        obs = self.observe(x)
        sa = self.slot_attention
        # every frame from its own seeds: how control encodes the current and the goal image
        # (u, p, sigma, attn)
        ind = sa.refine(obs["inputs"], obs["fg"], *sa.initial_state(obs["fg"], k))
        if independent or t == 1:
            recon = self.decoder.loss(x, *ind, self.background)
            return {"recon": recon, "total": recon}
        ind = tuple(v.unflatten(0, (b, t)) for v in ind)
        out = self.filter_from(obs["inputs"].unflatten(0, (b, t)), obs["fg"].unflatten(0, (b, t)),
                               actions.float(), tuple(v[:, 0] for v in ind))
        h, attn, priors = out["slots"], out["attn"], out["priors"]
        flat = lambda v: v.flatten(0, 1)  # noqa: E731
        recon = self.decoder.loss(x, flat(h[..., :dz]), flat(state_to_position(h[..., dz:])),
                                  flat(out["sigma"]), flat(attn), self.background)
        losses = {"recon": recon, "consistency": consistency_loss(h, priors)}
        # object slots, without the empty ones: [B, T-1, K-1]
        valid_t = ~empty_slots(out["sigma"][:, :-1, :-1])
        valid_next = ~empty_slots(ind[2][:, 1:, :-1])
        match, valid = pair_slots(attn[:, :-1, :-1], ind[3][:, 1:, :-1], valid_t, valid_next)
        losses["track"] = track_loss(priors[:, :, :-1, dz:], position_to_state(ind[1][:, 1:, :-1]),
                                     match, valid)
        total = (recon + weights.consistency * losses["consistency"]
                 + weights.track * losses["track"])
        if weights.identity > 0:  # z of an object must find its own z after it moved
            losses["identity"] = identity_nce(h[:, :-1, :-1, :dz], ind[0][:, 1:, :-1], match,
                                              weights.identity_temperature, valid, valid_next)
            total = total + weights.identity * losses["identity"]
        losses["total"] = total
        return losses
