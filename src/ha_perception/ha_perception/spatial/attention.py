"""Spatial slots seeded at foreground blobs: the ``cpu`` filter's object prior (no ground truth).

Three signals the data gives for free, and what this module makes of them:

* **The background is static.** :func:`estimate_background` takes the per-pixel median of
  training frames. ``|x - background|`` then marks the pixels that hold objects
  (:func:`foreground`), and the decoder's background component paints the median itself, so the
  slots compete for objects only.
* **Objects are compact blobs of foreground.** :func:`seed_slots` gives each connected
  component of foreground tokens a seed (a blob that holds several objects, such as a stack, is
  cut by a foreground-weighted k-means along its principal axis) and each object slot a starting
  position and spread. Symmetry is broken at initialisation, not by learning (the role SAVi's
  centre-of-mass conditioning plays, found here without labels). Seeds without an object are
  empty slots.
* **Identity does not depend on position.** :class:`SpatialSlotAttention` gives each slot a
  position p and a spread sigma (the mean and standard deviation of its attention over the token
  grid, as in Invariant Slot Attention) and adds a Gaussian log-prior ``-(x - p)^2 / (2 sigma^2)``
  to its attention logits. The features carry no absolute position, and with ``rel_hidden`` > 0
  the values also get an embedding of the slot-relative coordinates ``(x - p) / sigma`` (ISA's
  relative grid), so that z can describe an object's shape. The slot vector z thus carries what
  an object looks like wherever it stands; the state s is where it stands.

The last slot is the background slot: no position, a learned logit, and the median background
as its appearance. Slot layout of the entity h = (z, s) (paper §2.1): z is the slot vector
(width ``z_dim``), s = (p_x, p_y, 1 - p_x, 1 - p_y) with p in [0, 1] image coordinates (x to the
right, y down). Writing s with both p and 1 - p keeps it positive, so the cosine distance of
Table 6 (isolate, ranking) separates any two positions, and the squared Euclidean distance is
twice that of p.

Shapes:
    M   images, B batch, K slots (K - 1 objects + the background slot), N = G * G tokens
    D   slot vector width (Dz), S model image side, G token grid side
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ha_msgs_py.errors import UsageError

from ..core.slot_attention import SlotAttention, SlotAttentionConfig
from .infer import refine_fast
from .seeds import seed_slots

__all__ = ["SpatialConfig", "SpatialSlotAttention", "grid_coords", "position_to_state",
           "state_to_position", "STATE_DIM", "REL_RANGE", "TRAIN", "INFER", "FIXED", "PATHS"]

STATE_DIM = 4  #: s = (p_x, p_y, 1 - p_x, 1 - p_y)


@dataclass(frozen=True)
class SpatialConfig:
    """The foreground prior that seeds spatial slots, their attention, and the settings they
    infer with (the ``spatial`` section of :class:`.config.SpatialSlotsConfig`)."""

    #: summed |x - background| over RGB (in [0, 1]) above which a pixel is foreground
    fg_threshold: float = 0.12
    lloyd_steps: int = 8  #: k-means steps of the seeding
    sigma_min: float = 0.5  #: in tokens: the smallest spread a slot may take
    sigma_max: float = 0.25  #: in image widths: the largest
    #: hidden width of the relative-position embedding of the values (0: none)
    rel_hidden: int = 32
    #: initial weight of the Gaussian log-prior in the attention logits
    spatial_weight: float = 1.0
    #: initial weight of the appearance term q.k (learned; < 1 starts from the prior)
    appearance_weight: float = 1.0
    #: initial logit of the background slot: 3 spreads from a slot's centre
    background_logit: float = -4.5
    #: foreground tokens of one object, the training frames' mean (set at the start of training; 0:
    #: unknown)
    object_mass: float = 0.0
    #: a blob gets another seed only while each keeps this share of object_mass
    split_min: float = 0.75
    #: share of the learned appearance term q.k the attention keeps outside training (in eval
    #: mode, so in every evaluation and in control); 0: the Gaussian prior around each seed alone
    #: decides which tokens a slot reads, and q.k is not computed
    infer_appearance: float = 1.0
    #: outside training, the filter moves each object slot's predicted position at every later
    #: frame of a video onto one of that frame's own blob seeds (Hungarian on distance; z is
    #: still copied). False: the dynamics' prediction alone, as in the paper
    infer_reseed: bool = False
    #: outside training, empty seeds go to objects too small for a blob: components of partly
    #: foreground tokens that hold no blob token and at least this much foreground (tokens;
    #: :func:`.seeds.seed_slots`). 0: off, as in training
    infer_small_seeds: float = 0.0
    #: outside training, object seeds still empty then (fewer blobs and small objects than K - 1)
    #: go to the blobs with the most foreground per seed, without the ``split_min`` rule: two
    #: touching objects, such as a small one beside a large one, get a seed each
    #: (:func:`.seeds.seed_slots` ``fill``). False: off, as in training
    infer_fill_seeds: bool = False
    #: outside training, z is extended by this weight times the slot's mean foreground colour
    #: (RGB in [0, 1]; :meth:`.model.SpatialSlots.identity_features`): what align compares
    #: besides the learned z. 0: z alone
    align_colour: float = 0.0
    #: the same with the log of the foreground pixels the slot holds
    align_area: float = 0.0

    def __post_init__(self) -> None:
        if (self.fg_threshold <= 0 or self.lloyd_steps < 0 or self.sigma_min <= 0
            or not 0 < self.sigma_max <= 1):
            raise UsageError("SpatialConfig: fg_threshold, sigma_min > 0, lloyd_steps >= 0, 0 < "
                             "sigma_max <= 1")
        if self.spatial_weight <= 0 or self.appearance_weight <= 0:
            raise UsageError("SpatialConfig: spatial_weight and appearance_weight must be > 0")
        if self.object_mass < 0 or self.split_min <= 0 or self.rel_hidden < 0:
            raise UsageError("SpatialConfig: object_mass >= 0, split_min > 0 and rel_hidden >= 0 "
                             "are needed")
        for name in ("infer_appearance", "infer_small_seeds", "align_colour", "align_area"):
            if not 0 <= getattr(self, name) < float("inf"):
                raise UsageError(f"SpatialConfig: {name} must be finite and >= 0")


def grid_coords(grid: int) -> torch.Tensor:
    """Token centres in [0, 1]^2 as (x, y), raster order: [G * G, 2]."""
    c = (torch.arange(grid, dtype=torch.float32) + 0.5) / grid
    y, x = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([x, y], dim=-1).reshape(-1, 2)


def position_to_state(p: torch.Tensor) -> torch.Tensor:
    """p [..., 2] -> s [..., 4] = (p, 1 - p)."""
    return torch.cat([p, 1.0 - p], dim=-1)


def state_to_position(s: torch.Tensor) -> torch.Tensor:
    """s [..., 4] -> p [..., 2] (the mean of the two readings), clamped to the image."""
    return (0.5 * (s[..., :2] + 1.0 - s[..., 2:4])).clamp(0.0, 1.0)


REL_RANGE = 8.0  #: slot-relative coordinates are clamped to +-this many spreads


#: the arithmetic of :meth:`SpatialSlotAttention.refine`: the loop that training differentiates,
#: the same refinement regrouped into fewer kernels without autograd (:mod:`.infer`), and
#: that with shapes fixed by the input's alone (what ``torch.compile`` runs)
TRAIN, INFER, FIXED = "train", "infer", "fixed"
PATHS = (TRAIN, INFER, FIXED)


class SpatialSlotAttention(nn.Module):
    """Slot attention whose object slots carry a position p and a spread sigma (see the module
    doc), built around the :class:`ha_perception.core.slot_attention.SlotAttention` core
    (``core``): its layers, its slot vector (of width Dz: z alone, the state s is the position)
    and its iteration scheme.

    State of a slot set: (u [B, K, D], p [B, K, 2], sigma [B, K, 2]); the last slot is the
    background slot (its p and sigma are not used).
    """

    rel_range = REL_RANGE

    def __init__(self, slots: SlotAttentionConfig, input_dim: int, grid: int,
                 cfg: SpatialConfig) -> None:
        super().__init__()
        self.cfg, self.grid = cfg, grid
        # mu is every object slot's start; log_sigma is unused since object slots start from mu
        # alone (initial_state), and kept so that the weights of the first spatial runs load
        self.core = SlotAttention(slots, input_dim, width=slots.z_dim)
        d = self.core.width
        self.background = nn.Parameter(torch.zeros(1, 1, d))
        nn.init.xavier_uniform_(self.background)
        self.rel = (nn.Sequential(nn.Linear(2, cfg.rel_hidden), nn.ReLU(),
                                  nn.Linear(cfg.rel_hidden, d))
                    if cfg.rel_hidden else None)
        self.log_spatial = nn.Parameter(torch.tensor(float(np.log(cfg.spatial_weight))))
        self.log_appearance = nn.Parameter(torch.tensor(float(np.log(cfg.appearance_weight))))
        self.background_logit = nn.Parameter(torch.tensor(float(cfg.background_logit)))
        self.register_buffer("coords", grid_coords(grid), persistent=False)
        self.register_buffer("coords_sq", torch.cat([self.coords.square(), self.coords], -1),
                             persistent=False)

    @property
    def appearance(self) -> torch.Tensor:
        """The weight of the appearance term q.k: learned, times ``cfg.infer_appearance`` outside
        training."""
        weight = self.log_appearance.exp()
        return weight if self.training else weight * self.cfg.infer_appearance

    @property
    def sigma_bounds(self) -> tuple[float, float]:
        return self.cfg.sigma_min / self.grid, self.cfg.sigma_max

    def initial_state(self, fg: torch.Tensor, num_slots: int,
                      generator: torch.Generator | None = None):
        """Seeded slots for images with foreground fg [B, N]: (u, p, sigma), K = ``num_slots``.

        Deterministic: ``generator`` is accepted for the interface of unseeded slot attention and
        not used."""
        b = fg.shape[0]
        lo, hi = self.sigma_bounds
        small = 0.0 if self.training else self.cfg.infer_small_seeds
        p, sigma = seed_slots(fg, self.coords, num_slots - 1, self.cfg.lloyd_steps, lo, hi,
                              self.cfg.split_min * self.cfg.object_mass, small,
                              fill=self.cfg.infer_fill_seeds and not self.training)
        # the seeds break the symmetry between slots, so every object slot starts from the same
        # learned vector: its first attention is decided by its position, and z comes out a
        # function of the image alone (no draw from N(mu, sigma^2) to forget)
        mu = self.core.mu
        u = torch.cat([mu.expand(b, num_slots - 1, -1), self.background.expand(b, 1, -1)], 1)
        p = torch.cat([p, p.new_full((b, 1, 2), 0.5)], 1)
        sigma = torch.cat([sigma, sigma.new_full((b, 1, 2), 1.0)], 1)
        return u, p, sigma

    def refine(self, inputs: torch.Tensor, fg: torch.Tensor, u: torch.Tensor, p: torch.Tensor,
               sigma: torch.Tensor, iterations: int | None = None, path: str = TRAIN):
        """Refine (u, p, sigma) against inputs [B, N, Din] with foreground fg [B, N]:
        ``iterations`` steps (the training setting if None). Returns (u, p, sigma, attn [B, K, N]).

        ``path`` picks the arithmetic (:data:`PATHS`): ``train``, the loop of :meth:`_step`;
        ``infer``, the same refinement in fewer kernels and without autograd
        (:func:`.infer.refine_fast`, what :meth:`ha_perception.api.Perception.encode` runs);
        ``fixed``, that with every token's relative values read, so that no shape depends on the
        data (what ``torch.compile`` runs). The three agree up to float rounding.
        """
        if path not in PATHS:
            raise UsageError(f"unknown refinement path {path!r}; choose one of {', '.join(PATHS)}")
        iterations = self.core.cfg.iterations if iterations is None else int(iterations)
        with torch.autocast(device_type=inputs.device.type, enabled=False):
            if path != TRAIN:
                return refine_fast(self, inputs, fg, u, p, sigma, iterations,
                                   every_token=path == FIXED)
            k, v = self.core.keys_values(inputs.float())
            fg = fg.float()
            state, attn = self.core.iterate(lambda *s: self._step(*s, k, v, fg),
                                            (u.float(), p.float(), sigma.float()), iterations)
        return (*state, attn)

    def logits(self, u: torch.Tensor, p: torch.Tensor, sigma: torch.Tensor,
               k: torch.Tensor) -> torch.Tensor:
        """Appearance q.k plus the Gaussian log-prior of each object slot; [B, K, N]."""
        q = self.core.to_q(self.core.norm_slots(u))
        app = self.appearance * torch.einsum("bnd,bkd->bkn", k, q)
        # sum_c ((x_c - p_c) / sigma_c)^2 expanded into one [N, 4] x [B, K, 4] product: the same
        # quadratic without a [B, K, N, 2] tensor, faster and equal up to float rounding
        # (benchmarks/results/perception-notes.md)
        inv = sigma.reciprocal().square()
        coef = torch.cat([inv, -2.0 * p * inv], -1)
        sq = torch.einsum("nf,bkf->bkn", self.coords_sq,
                          coef) + (p * p * inv).sum(-1, keepdim=True)
        prior = -0.5 * self.log_spatial.exp() * sq
        prior = torch.cat([prior[:, :-1], self.background_logit.expand_as(prior[:, -1:])], 1)
        return app + prior

    def locate(self, attn: torch.Tensor, fg: torch.Tensor, p: torch.Tensor,
               sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Position and spread of each object slot over the foreground it owns: attn [B, K, N] of
        every slot (the background slot last), fg [B, N], and the object slots' p, sigma
        [B, K-1, 2] -> their new (p, sigma) [B, K-1, 2].

        A slot's weights are its attention on the tokens it wins (argmax over slots), times their
        foreground share. Over all tokens, the attention a slot keeps everywhere would pull its
        mean toward the image centre; over the background it claims next to its object, its
        spread would grow each iteration (and with it the prior, and the claim). A slot that owns
        no foreground keeps p and sigma.
        """
        lo, hi = self.sigma_bounds
        obj = attn[:, :-1]
        # the winners by comparison with the max, not one_hot(argmax): faster (perception-notes.md)
        own = obj * (obj >= attn.amax(1, keepdim=True)) * fg[:, None]
        mass = own.sum(-1, keepdim=True)
        # E[x^2] and E[x] in one product; the variance is E[x^2] - E[x]^2 (the weights sum to 1
        # where a slot owns foreground). The division comes before the product: dividing the
        # moments after it rounds differently, enough to move a slot's z
        moments = torch.bmm(own / mass.clamp_min(1e-6), self.coords_sq.expand(len(obj), -1, -1))
        p_new = moments[..., 2:]
        var = (moments[..., :2] - p_new.square()).clamp_min(0.0)
        sigma_new = (var + 1e-9).sqrt().clamp(lo, hi)
        found = mass > 1e-3
        return torch.where(found, p_new, p), torch.where(found, sigma_new, sigma)

    def _step(self, u, p, sigma, k, v, fg):
        """One training-path iteration: (u, p, sigma) -> (u, p, sigma, attn)."""
        num_slots = u.shape[1]
        attn = self.logits(u, p, sigma, k).softmax(dim=1)  # competition over slots
        # object slots read the foreground they attend to, the background slot what it attends to
        w = attn * torch.cat([fg[:, None].expand(-1, num_slots - 1, -1),
                              torch.ones_like(fg)[:, None]], 1)
        # [B, K, N], a weighted mean over tokens
        eps = self.core.cfg.eps
        w = (w + eps) / (w + eps).sum(-1, keepdim=True)
        updates = torch.einsum("bkn,bnd->bkd", w, v)
        if self.rel is not None:
            rel = ((self.coords[None, None]
                    - p[:, :, None]) / sigma[:, :, None]).clamp(-REL_RANGE, REL_RANGE)
            # w sums to 1 over tokens and the last layer is affine, so the weighted mean of the
            # slot-relative values is that layer applied to the weighted mean of its hidden units:
            # the same sum without the [B, K, N, d] tensor (perception-notes.md)
            hidden = self.rel[1](self.rel[0](rel))
            updates = updates + self.rel[2](torch.einsum("bkn,bknh->bkh", w, hidden))
        u = self.core.update(u, updates)
        # the background slot has no position
        po, so = self.locate(attn, fg, p[:, :-1], sigma[:, :-1])
        return u, torch.cat([po, p[:, -1:]], 1), torch.cat([so, sigma[:, -1:]], 1), attn
