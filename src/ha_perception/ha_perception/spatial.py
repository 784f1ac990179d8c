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
import torch.nn.functional as F
from torch import nn
from ha_msgs_py.errors import UsageError

__all__ = ["SpatialConfig", "SpatialSlotAttention", "RelativeDecoder", "RelativeDecoderConfig", "pair_slots",
           "track_loss", "identity_nce", "estimate_background", "foreground",
           "seed_slots", "empty_slots", "grid_coords", "position_to_state", "state_to_position", "STATE_DIM", "measure_object_mass"]

STATE_DIM = 4  #: s = (p_x, p_y, 1 - p_x, 1 - p_y)


@dataclass(frozen=True)
class SpatialConfig:
    """Spatial slots (``enabled``) and the foreground prior that seeds them."""

    enabled: bool = False
    fg_threshold: float = 0.12  #: summed |x - background| over RGB (in [0, 1]) above which a pixel is foreground
    lloyd_steps: int = 8  #: k-means steps of the seeding
    sigma_min: float = 0.5  #: in tokens: the smallest spread a slot may take
    sigma_max: float = 0.25  #: in image widths: the largest
    rel_hidden: int = 32  #: hidden width of the relative-position embedding of the values (0: none)
    spatial_weight: float = 1.0  #: initial weight of the Gaussian log-prior in the attention logits
    appearance_weight: float = 1.0  #: initial weight of the appearance term q.k (learned; < 1 starts from the prior)
    background_logit: float = -4.5  #: initial logit of the background slot: 3 spreads from a slot's centre
    #: foreground tokens of one object, the training frames' mean (set at the start of training; 0: unknown)
    object_mass: float = 0.0
    split_min: float = 0.75  #: a blob gets another seed only while each keeps this share of object_mass

    def __post_init__(self) -> None:
        if self.fg_threshold <= 0 or self.lloyd_steps < 0 or self.sigma_min <= 0 or not 0 < self.sigma_max <= 1:
            raise UsageError("SpatialConfig: fg_threshold, sigma_min > 0, lloyd_steps >= 0, 0 < sigma_max <= 1")
        if self.spatial_weight <= 0 or self.appearance_weight <= 0:
            raise UsageError("SpatialConfig: spatial_weight and appearance_weight must be > 0")
        if self.object_mass < 0 or self.split_min <= 0 or self.rel_hidden < 0:
            raise UsageError("SpatialConfig: object_mass >= 0, split_min > 0 and rel_hidden >= 0 are needed")


@dataclass(frozen=True)
class RelativeDecoderConfig:
    """:class:`RelativeDecoder`: ``layers`` hidden layers of width ``hidden`` per token."""

    hidden: int = 64
    layers: int = 2
    kind: str = "relative"


def empty_slots(sigma: torch.Tensor) -> torch.Tensor:
    """Which slots are empty (seeded without an object): sigma [..., K, 2] -> [..., K] bool."""
    return sigma[..., 0] < 10 * EMPTY_SIGMA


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


def estimate_background(frames: torch.Tensor) -> torch.Tensor:
    """Per-pixel median of frames [F, C, S, S] -> [C, S, S] (the empty scene).

    Each pixel shows the background in most frames (objects cover a few percent of the image and
    move between episodes), so the median recovers the empty scene without rendering it.
    """
    if frames.ndim != 4 or len(frames) == 0:
        raise UsageError(f"background estimation needs frames [F, C, S, S], got {tuple(frames.shape)}")
    return frames.median(dim=0).values


def foreground(x: torch.Tensor, background: torch.Tensor, threshold: float, patch: int) -> torch.Tensor:
    """Share of foreground pixels per token: x [M, 3, S, S], background [3, S, S] -> [M, N] in [0, 1]."""
    diff = (x - background).abs().sum(1, keepdim=True)  # [M, 1, S, S]
    fg = (diff > threshold).float()
    if patch > 1:
        fg = F.avg_pool2d(fg, patch)
    return fg.flatten(1)


def measure_object_mass(x: torch.Tensor, background: torch.Tensor, threshold: float, patch: int,
                        num_objects: int) -> float:
    """Foreground tokens per object over frames x [F, 3, S, S] that all show ``num_objects`` objects."""
    return float(foreground(x, background, threshold, patch).sum(-1).mean()) / max(int(num_objects), 1)


REL_RANGE = 8.0  #: slot-relative coordinates are clamped to +-this many spreads
MIN_SEED_TOKENS = 1.0  #: a blob is never split into parts of fewer foreground tokens than this

#: where a seed without an object goes: off the image, so that its Gaussian prior reaches no token
EMPTY_POSITION = -1.0
EMPTY_SIGMA = 1e-6


@torch.no_grad()
def seed_slots(fg: torch.Tensor, coords: torch.Tensor, num_objects: int, steps: int,
               sigma_min: float, sigma_max: float, min_mass: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Object seeds from the foreground: (p [M, k, 2], sigma [M, k, 2]) for fg [M, N], coords [N, 2].

    Per image: the connected components of the foreground tokens (fg > 1/2) are the candidate
    objects. Each gets one seed; seeds left over go, one at a time, to the component with the
    most foreground per seed (a stack of three blocks gets three) while every seed of it keeps
    at least ``min_mass`` tokens, and ``steps`` Lloyd steps of a foreground-weighted k-means
    inside a component place its seeds (initialised at quantiles along its principal axis, so a
    stack is cut across). With more components than seeds the heaviest are kept. Seeds left
    over after that (an image with fewer objects than seeds, such as a partial goal) are empty
    slots: off the image with a vanishing spread, so that they attend to nothing.
    """
    from scipy import ndimage

    m, n = fg.shape
    k = int(num_objects)
    g = int(round(n ** 0.5))
    w_all = fg.detach().float().cpu().numpy()
    xy = coords.cpu().numpy()
    p = np.full((m, k, 2), EMPTY_POSITION, np.float32)
    sigma = np.full((m, k, 2), EMPTY_SIGMA, np.float32)
    for i in range(m):
        w = w_all[i]
        labels, count = ndimage.label((w > 0.5).reshape(g, g), structure=np.ones((3, 3)))
        labels = labels.ravel()
        comps = [np.flatnonzero(labels == c) for c in range(1, count + 1)]
        mass = np.array([w[c].sum() for c in comps])
        keep = np.argsort(-mass, kind="stable")[:k]
        comps, mass = [comps[j] for j in keep], mass[keep]
        seeds = np.ones(len(comps), dtype=int)
        for _ in range(k - len(comps) if comps else 0):
            best = int(np.argmax(mass / seeds))
            if mass[best] / (seeds[best] + 1) < max(min_mass, MIN_SEED_TOKENS) or seeds[best] >= len(comps[best]):
                break  # no blob holds another object: the rest stay empty
            seeds[best] += 1
        slot = 0
        for tokens, count_c in zip(comps, seeds):
            cp, cs = _split(xy[tokens], w[tokens], int(count_c), steps)
            p[i, slot:slot + count_c], sigma[i, slot:slot + count_c] = cp, np.clip(cs, sigma_min, sigma_max)
            slot += count_c
    return torch.from_numpy(p).to(coords), torch.from_numpy(sigma).to(coords)


def _split(xy: np.ndarray, w: np.ndarray, k: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """k seeds inside one component: weighted k-means from quantiles along the principal axis."""
    mean = (w[:, None] * xy).sum(0) / w.sum()
    if k == 1:
        var = (w[:, None] * (xy - mean) ** 2).sum(0) / w.sum()
        return mean[None], np.sqrt(var)[None]
    centred = xy - mean
    cov = (w[:, None, None] * centred[:, :, None] * centred[:, None, :]).sum(0) / w.sum()
    axis = np.linalg.eigh(cov)[1][:, -1]
    proj = centred @ axis
    order = np.argsort(proj, kind="stable")
    cum = np.cumsum(w[order]) / w.sum()
    centres = np.stack([xy[order[min(np.searchsorted(cum, (j + 0.5) / k), len(order) - 1)]] for j in range(k)])
    for _ in range(steps):
        assign = ((xy[:, None] - centres[None]) ** 2).sum(-1).argmin(1)
        for j in range(k):
            mine = assign == j
            if mine.any():
                centres[j] = (w[mine, None] * xy[mine]).sum(0) / w[mine].sum()
    assign = ((xy[:, None] - centres[None]) ** 2).sum(-1).argmin(1)
    spread = np.zeros((k, 2))
    for j in range(k):
        mine = assign == j
        if mine.any():
            spread[j] = np.sqrt((w[mine, None] * (xy[mine] - centres[j]) ** 2).sum(0) / w[mine].sum())
    return centres, spread


class SpatialSlotAttention(nn.Module):
    """Slot attention whose object slots carry a position p and a spread sigma (see the module doc).

    State of a slot set: (u [B, K, D], p [B, K, 2], sigma [B, K, 2]); the last slot is the
    background slot (its p and sigma are not used).
    """

    def __init__(self, slot_dim: int, mlp_hidden: int, iterations: int, implicit: bool, input_dim: int,
                 grid: int, cfg: SpatialConfig, eps: float = 1e-8) -> None:
        super().__init__()
        self.cfg, self.iterations, self.implicit, self.eps = cfg, iterations, implicit, eps
        self.grid = grid
        d = slot_dim
        self.mu = nn.Parameter(torch.zeros(1, 1, d))
        # unused since object slots start from mu alone (initial_state); kept so that the weights of
        # the first spatial runs, which drew from N(mu, sigma^2), load unchanged
        self.log_sigma = nn.Parameter(torch.zeros(1, 1, d))
        self.background = nn.Parameter(torch.zeros(1, 1, d))
        nn.init.xavier_uniform_(self.mu)
        nn.init.xavier_uniform_(self.log_sigma)
        nn.init.xavier_uniform_(self.background)
        self.norm_inputs = nn.LayerNorm(input_dim)
        self.norm_slots = nn.LayerNorm(d)
        self.norm_mlp = nn.LayerNorm(d)
        self.to_q = nn.Linear(d, d, bias=False)
        self.to_k = nn.Linear(input_dim, d, bias=False)
        self.to_v = nn.Linear(input_dim, d, bias=False)
        self.rel = (nn.Sequential(nn.Linear(2, cfg.rel_hidden), nn.ReLU(), nn.Linear(cfg.rel_hidden, d))
                    if cfg.rel_hidden else None)
        self.gru = nn.GRUCell(d, d)
        self.mlp = nn.Sequential(nn.Linear(d, mlp_hidden), nn.ReLU(), nn.Linear(mlp_hidden, d))
        self.log_spatial = nn.Parameter(torch.tensor(float(np.log(cfg.spatial_weight))))
        self.log_appearance = nn.Parameter(torch.tensor(float(np.log(cfg.appearance_weight))))
        self.background_logit = nn.Parameter(torch.tensor(float(cfg.background_logit)))
        self.register_buffer("coords", grid_coords(grid), persistent=False)
        self.register_buffer("coords_sq", torch.cat([self.coords.square(), self.coords], -1), persistent=False)

    @property
    def sigma_bounds(self) -> tuple[float, float]:
        return self.cfg.sigma_min / self.grid, self.cfg.sigma_max

    def initial_state(self, fg: torch.Tensor, num_slots: int, generator: torch.Generator | None = None):
        """Seeded slots for images with foreground fg [B, N]: (u, p, sigma), K = ``num_slots``.

        Deterministic: ``generator`` is accepted for the interface of unseeded slot attention and
        not used."""
        b = fg.shape[0]
        lo, hi = self.sigma_bounds
        p, sigma = seed_slots(fg, self.coords, num_slots - 1, self.cfg.lloyd_steps, lo, hi,
                              self.cfg.split_min * self.cfg.object_mass)
        # the seeds break the symmetry between slots, so every object slot starts from the same
        # learned vector: its first attention is decided by its position, and z comes out a
        # function of the image alone (no draw from N(mu, sigma^2) to forget)
        u = torch.cat([self.mu.expand(b, num_slots - 1, -1), self.background.expand(b, 1, -1)], 1)
        p = torch.cat([p, p.new_full((b, 1, 2), 0.5)], 1)
        sigma = torch.cat([sigma, sigma.new_full((b, 1, 2), 1.0)], 1)
        return u, p, sigma

    def forward(self, inputs: torch.Tensor, fg: torch.Tensor, u: torch.Tensor, p: torch.Tensor,
                sigma: torch.Tensor, iterations: int | None = None):
        """Refine (u, p, sigma) against inputs [B, N, Din] with foreground fg [B, N].

        Returns (u, p, sigma, attn [B, K, N]).
        """
        iterations = self.iterations if iterations is None else int(iterations)
        with torch.autocast(device_type=inputs.device.type, enabled=False):
            x = self.norm_inputs(inputs.float())
            k = self.to_k(x) * (u.shape[-1] ** -0.5)
            v = self.to_v(x)
            u, p, sigma, fg = u.float(), p.float(), sigma.float(), fg.float()
            attn = None
            for i in range(iterations):
                if self.implicit and i == iterations - 1 and iterations > 1:
                    u, p, sigma = u.detach(), p.detach(), sigma.detach()
                u, p, sigma, attn = self._step(u, p, sigma, k, v, fg)
        return u, p, sigma, attn

    def logits(self, u: torch.Tensor, p: torch.Tensor, sigma: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """Appearance q.k plus the Gaussian log-prior of each object slot; [B, K, N]."""
        q = self.to_q(self.norm_slots(u))
        app = self.log_appearance.exp() * torch.einsum("bnd,bkd->bkn", k, q)
        # sum_c ((x_c - p_c) / sigma_c)^2 expanded into one [N, 4] x [B, K, 4] product: the same
        # quadratic without a [B, K, N, 2] tensor (5x faster; differs by float rounding only)
        inv = sigma.reciprocal().square()
        coef = torch.cat([inv, -2.0 * p * inv], -1)
        sq = torch.einsum("nf,bkf->bkn", self.coords_sq, coef) + (p * p * inv).sum(-1, keepdim=True)
        prior = -0.5 * self.log_spatial.exp() * sq
        prior = torch.cat([prior[:, :-1], self.background_logit.expand_as(prior[:, -1:])], 1)
        return app + prior

    def locate(self, attn: torch.Tensor, fg: torch.Tensor, p: torch.Tensor,
               sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Position and spread of each slot over the foreground it owns.

        A slot's weights are its attention on the tokens it wins (argmax over slots), times their
        foreground share. Over all tokens, the attention a slot keeps everywhere would pull its
        mean toward the image centre; over the background it claims next to its object, its
        spread would grow each iteration (and with it the prior, and the claim). A slot that owns
        no foreground keeps p and sigma.
        """
        lo, hi = self.sigma_bounds
        own = attn * (attn >= attn.amax(1, keepdim=True)).to(attn) * fg[:, None]  # 25x faster than one_hot(argmax)
        mass = own.sum(-1, keepdim=True)
        w = own / mass.clamp_min(1e-6)
        # E[x^2] and E[x] in one product; the variance is E[x^2] - E[x]^2 (w sums to 1 where a
        # slot owns foreground)
        moments = torch.einsum("bkn,nf->bkf", w, self.coords_sq)
        p_new = moments[..., 2:]
        var = (moments[..., :2] - p_new.square()).clamp_min(0.0)
        sigma_new = (var + 1e-9).sqrt().clamp(lo, hi)
        found = mass > 1e-3
        return torch.where(found, p_new, p), torch.where(found, sigma_new, sigma)

    def _step(self, u, p, sigma, k, v, fg):
        b, num_slots, d = u.shape
        attn = self.logits(u, p, sigma, k).softmax(dim=1)  # competition over slots
        # object slots read the foreground they attend to, the background slot what it attends to
        w = attn * torch.cat([fg[:, None].expand(-1, num_slots - 1, -1), torch.ones_like(fg)[:, None]], 1)
        w = (w + self.eps) / (w + self.eps).sum(-1, keepdim=True)  # [B, K, N], a weighted mean over tokens
        updates = torch.einsum("bkn,bnd->bkd", w, v)
        if self.rel is not None:
            rel = ((self.coords[None, None] - p[:, :, None]) / sigma[:, :, None]).clamp(-REL_RANGE, REL_RANGE)
            # w sums to 1 over tokens and the last layer is affine, so the weighted mean of the
            # slot-relative values is that layer applied to the weighted mean of its hidden units:
            # the same sum without the [B, K, N, d] tensor (a third of an encode at rel_hidden=32)
            hidden = self.rel[1](self.rel[0](rel))
            updates = updates + self.rel[2](torch.einsum("bkn,bknh->bkh", w, hidden))
        u = self.gru(updates.reshape(-1, d), u.reshape(-1, d)).reshape(b, num_slots, d)
        u = u + self.mlp(self.norm_mlp(u))
        p_new, sigma_new = self.locate(attn, fg, p, sigma)
        keep = torch.zeros(1, num_slots, 1, dtype=torch.bool, device=u.device)
        keep[:, -1] = True  # the background slot has no position
        return u, torch.where(keep, p, p_new), torch.where(keep, sigma, sigma_new), attn


class RelativeDecoder(nn.Module):
    """Spatial-broadcast decoder in slot-relative coordinates, mixed through slot attention's masks.

    Each object slot decodes, at every token, its P x P RGB patch from ``proj(u) + pos((x - p) /
    sigma)``; the background slot's RGB is the median background. The mixture weights are slot
    attention's masks, so the reconstruction trains them directly (the E-step of the mixture).
    With P > 1 each slot also decodes P x P alpha logits, and the weights become
    softmax_k(log attn_k + alpha_k): attention says which slot owns a token, the decoder shapes
    the mask inside it. Loss: squared error summed per image.
    """

    def __init__(self, slot_dim: int, hidden: int, layers: int, grid: int, patch: int, channels: int = 3) -> None:
        super().__init__()
        self.grid, self.patch, self.channels = grid, patch, channels
        self.out_dim, self.alpha_dim = patch * patch * channels, (patch * patch if patch > 1 else 0)
        self.slot_proj = nn.Linear(slot_dim, hidden)
        self.pos = nn.Linear(2, hidden)
        body: list[nn.Module] = []
        for _ in range(layers):
            body += [nn.ReLU(), nn.Linear(hidden, hidden)]
        body += [nn.ReLU(), nn.Linear(hidden, self.out_dim + self.alpha_dim)]
        self.net = nn.Sequential(*body)
        self.background_alpha = nn.Parameter(torch.zeros(1))
        self.register_buffer("coords", grid_coords(grid), persistent=False)

    def forward(self, u, p, sigma, attn, background):
        """-> (values [B, K, N, P*P*C], log-masks [B, K, N, P*P]); background [3, G*P, G*P]."""
        b, k, _ = u.shape
        obj = slice(0, k - 1)
        # farther than a few spreads the coordinates say nothing (and an empty slot's are huge)
        rel = ((self.coords[None, None] - p[:, obj, None]) / sigma[:, obj, None]).clamp(-REL_RANGE, REL_RANGE)
        out = self.net(self.slot_proj(u[:, obj]).unsqueeze(2) + self.pos(rel))
        values, alpha = out.split([self.out_dim, self.alpha_dim], dim=-1)
        values = torch.sigmoid(values)
        g, pp, c = self.grid, self.patch, self.channels
        bg = background.reshape(c, g, pp, g, pp).permute(1, 3, 2, 4, 0).reshape(1, 1, g * g, pp * pp * c)
        values = torch.cat([values, bg.expand(b, 1, -1, -1)], 1)
        log_attn = attn.clamp_min(1e-6).log().unsqueeze(-1)  # [B, K, N, 1]
        if not self.alpha_dim:
            return values, log_attn - log_attn.logsumexp(1, keepdim=True)
        alpha = torch.cat([alpha, self.background_alpha.expand(b, 1, g * g, pp * pp)], 1)
        return values, (alpha + log_attn).log_softmax(dim=1)

    def reconstruct(self, u, p, sigma, attn, background):
        """(image [B, C, S, S], masks [B, K, S, S])."""
        values, log_masks = self(u, p, sigma, attn, background)
        masks = log_masks.exp()
        b, k, n, _ = values.shape
        pp, g, c = self.patch, self.grid, self.channels
        masks = masks.expand(b, k, n, pp * pp)
        mixed = (values.view(b, k, n, pp * pp, c) * masks.unsqueeze(-1)).sum(1)
        image = mixed.view(b, g, g, pp, pp, c).permute(0, 5, 1, 3, 2, 4).reshape(b, c, g * pp, g * pp)
        full = masks.reshape(b, k, g, g, pp, pp).permute(0, 1, 2, 4, 3, 5).reshape(b, k, g * pp, g * pp)
        return image, full

    def loss(self, target, u, p, sigma, attn, background) -> torch.Tensor:
        image, _ = self.reconstruct(u, p, sigma, attn, background)
        return ((image - target) ** 2).sum(dim=(1, 2, 3)).mean()


@torch.no_grad()
def pair_slots(attn_t: torch.Tensor, attn_next: torch.Tensor, valid_t: torch.Tensor | None = None,
               valid_next: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Which slot of the next frame is slot k of this one: attn_t, attn_next [..., K, N] -> [..., K].

    Hungarian matching on attention overlap. Between two frames of the dataset exactly one object
    moved, so the overlap pairs every other object with itself, and the one pair left over is the
    moved object before and after: the free signal the track and identity terms learn from.
    Slots outside ``valid_t`` / ``valid_next`` [..., K] (empty slots) are matched last, and the
    second result says which pairs join two valid slots.
    """
    from scipy.optimize import linear_sum_assignment

    lead, k = attn_t.shape[:-2], attn_t.shape[-2]
    vt = torch.ones(attn_t.shape[:-1], dtype=torch.bool, device=attn_t.device) if valid_t is None else valid_t
    vn = torch.ones(attn_next.shape[:-1], dtype=torch.bool, device=attn_t.device) if valid_next is None else valid_next
    overlap = torch.einsum("...kn,...jn->...kj", attn_t, attn_next).float()
    overlap = torch.where(vt[..., :, None] & vn[..., None, :], overlap, torch.full_like(overlap, -1e6))
    overlap = overlap.cpu().numpy().reshape(-1, k, k)
    match = np.stack([linear_sum_assignment(-o)[1] for o in overlap]) if len(overlap) else np.zeros((0, k), int)
    match = torch.as_tensor(match.reshape(*lead, k), device=attn_t.device)
    return match, vt & torch.gather(vn, -1, match)


def _masked_mean(x: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Mean of x over the ``valid`` entries (all where None; 0 when none is valid)."""
    if valid is None:
        return x.mean()
    v = valid.to(x)
    return (x * v).sum() / v.sum().clamp_min(1)


def track_loss(prior_s: torch.Tensor, next_s: torch.Tensor, match: torch.Tensor,
               valid: torch.Tensor | None = None) -> torch.Tensor:
    """Squared error of predicted states prior_s [..., K, Ds] against the paired slots' next_s [..., K, Ds]
    (mean over the ``valid`` pairs)."""
    target = torch.gather(next_s, -2, match[..., None].expand(*match.shape, next_s.shape[-1]))
    return _masked_mean(((prior_s - target.detach()) ** 2).sum(-1), valid)


def identity_nce(z_t: torch.Tensor, z_next: torch.Tensor, match: torch.Tensor, temperature: float,
                 valid: torch.Tensor | None = None, valid_next: torch.Tensor | None = None) -> torch.Tensor:
    """InfoNCE: slot k's z [..., K, Dz] must be nearest (Euclidean, Alg. 2's align cost) to its
    paired slot's z in the next frame among that frame's K slots; mean cross-entropy over the
    ``valid`` pairs, with the next frame's empty slots (outside ``valid_next``) no candidates."""
    k = z_t.shape[-2]
    d = torch.cdist(z_t.reshape(-1, k, z_t.shape[-1]), z_next.reshape(-1, k, z_next.shape[-1])) ** 2
    logits = -d / temperature
    if valid_next is not None:
        logits = logits.masked_fill(~valid_next.reshape(-1, 1, k), -1e9)
    ce = F.cross_entropy(logits.reshape(-1, k), match.reshape(-1), reduction="none")
    return _masked_mean(ce, None if valid is None else valid.reshape(-1))
