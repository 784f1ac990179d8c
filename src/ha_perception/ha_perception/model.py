"""dSLATE: SLATE's slot attention evolved over a video by the transformer dynamics (§2.1, Eq. 1).

Shapes:
    B   videos in a batch, T frames per video, M = B * T images
    H,W input image side; S model image side (config.image_size)
    G   token grid side (S / patch; S / 4 with the dVAE), N = G * G tokens
    E   token embedding width
    K   slots, D = Dz + Ds slot width (h^k = (z^k, s^k))
    A   action width (6)

The filter (Eq. 1):  h_0 = SA(ĥ_0, o_0) with ĥ_0 ~ N(μ, σ²) i.i.d.;
                     ĥ_{t+1} = [z_t, ŝ_{t+1}],  ŝ_{t+1} = TD(s_t, [s_t, a_t]);
                     h_{t+1} = SA(ĥ_{t+1}, o_{t+1}).
Starting frame t+1 from the prediction keeps slot k on the same object over time, which
``isolate`` (Alg. 1) relies on.

Losses over whole videos (App. B.1): the dVAE's pixel MSE (only it trains the dVAE), the decoder
loss of every posterior h_t (token CE for SLATE's decoder, pixel MSE for the mixture decoder), a
decoder loss of every prior ĥ_{t+1} weighted by ``pred_weight``, and a consistency term
Σ_d (h_{t+1} − ĥ_{t+1})² weighted by ``consistency_weight`` that trains the dynamics toward what
slot attention then infers and keeps z steady along a video. Beyond the paper, an optional
identity term (``identity_weight``, :meth:`DSlate.identity_loss`) trains z for Alg. 2's align.
"""
from __future__ import annotations

import torch
from torch import nn

from ha_msgs_py.errors import UsageError

from .config import ModelConfig
from .decoder import TokenEmbedding, TransformerDecoder
from .dvae import DVAE
from .dynamics import Dynamics
from .encoder import ConvEncoder, prepare_images
from .identity import identity_loss
from .mixture import MixtureDecoder
from .relative_decoder import RelativeDecoder
from .slot_attention import SlotAttention
from .spatial import (
    SpatialSlotAttention,
    empty_slots,
    estimate_background,
    foreground,
    identity_nce,
    pair_slots,
    position_to_state,
    state_to_position,
    track_loss,
)

__all__ = ["DSlate", "ConvEncoder", "prepare_images"]


class DSlate(nn.Module):
    """The Level-1 model: images (+ actions) -> entities h = (z, s) and their masks."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        e, sc = cfg.token_dim, cfg.slots
        self.spatial = cfg.spatial.enabled
        if cfg.uses_dvae:
            self.dvae = DVAE(cfg.dvae)
            self.embedding = TokenEmbedding(cfg.dvae.vocab_size, e, cfg.num_tokens, cfg.dropout)
        else:  # spatial slots see the frame and its difference from the background, and no position
            self.conv = ConvEncoder(cfg, channels=6 if self.spatial else 3, position=not self.spatial)
        self.input_mlp = nn.Sequential(nn.LayerNorm(e), nn.Linear(e, e), nn.ReLU(), nn.Linear(e, e))
        if self.spatial:
            self.slot_attention = SpatialSlotAttention(sc.z_dim, sc.mlp_hidden, sc.iterations, sc.implicit, e,
                                                       cfg.grid, cfg.spatial, sc.eps)
            self.decoder = RelativeDecoder(sc.z_dim, cfg.decoder.hidden, cfg.decoder.layers, cfg.grid, cfg.patch)
            # the empty scene at the model's input size, estimated from the training data (set_background)
            self.register_buffer("background", torch.zeros(3, cfg.image_size, cfg.image_size))
        else:
            self.slot_attention = SlotAttention(sc, e)
            if cfg.decoder.kind == "transformer":
                self.decoder = TransformerDecoder(cfg.decoder, self.embedding, sc.slot_dim, cfg.dvae.vocab_size)
            else:
                vocab = cfg.dvae.vocab_size if cfg.uses_dvae else 0
                self.decoder = MixtureDecoder(cfg.decoder, sc.slot_dim, cfg.grid, cfg.patch, vocab)
        self.dynamics = Dynamics(cfg.dynamics, sc.z_dim, sc.s_dim)

    # ---- observation side ----------------------------------------------------------------
    def prepare(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 images [..., H, W, 3] -> float [..., 3, S, S] in [0, 1], resized to the model size."""
        return prepare_images(images, self.cfg.image_size)

    def observe(self, x: torch.Tensor, step: int = 0) -> dict[str, torch.Tensor]:
        """Frames x [M, 3, S, S] -> {"inputs" [M, N, E], "target", and "dvae_mse" [] with a dVAE}.

        The target is what the decoder reconstructs: hard token ids [M, N] (detached) or the frames.
        """
        out: dict[str, torch.Tensor] = {}
        if self.cfg.uses_dvae:
            d = self.dvae(x, self.cfg.dvae.tau(step), sample=self.training)
            ids = d["ids"]
            out.update(target=ids, dvae_mse=d["mse"], inputs=self.embedding(ids))
        elif self.spatial:
            bg = self.background
            out.update(target=x, inputs=self.conv(torch.cat([x, x - bg], 1)),
                       fg=foreground(x, bg, self.cfg.spatial.fg_threshold, self.cfg.patch))
        else:
            out.update(target=x, inputs=self.conv(x))
        out["inputs"] = self.input_mlp(out["inputs"])
        return out

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    @torch.no_grad()
    def set_background(self, frames: torch.Tensor) -> None:
        """The background of spatial slots from uint8 training frames [F, H, W, 3] (their median)."""
        self.background.copy_(estimate_background(self.prepare(frames.to(self.device))))

    def encode(self, images: torch.Tensor, actions: torch.Tensor | None = None, num_slots: int | None = None,
               iterations: int | None = None, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """uint8 videos [B, T, H, W, 3] (+ actions [B, T-1, A]) -> :meth:`filter`'s outputs (on the model's device)."""
        images = images.to(self.device)
        actions = None if actions is None else actions.to(self.device)
        b, t = images.shape[:2]
        obs = self.observe(self.prepare(images).flatten(0, 1))
        fg = obs["fg"].unflatten(0, (b, t)) if "fg" in obs else None
        return self.filter(obs["inputs"].unflatten(0, (b, t)), actions, num_slots, iterations, generator, fg)

    # ---- the filter (Eq. 1) --------------------------------------------------------------
    def filter(self, inputs: torch.Tensor, actions: torch.Tensor | None = None, num_slots: int | None = None,
               iterations: int | None = None, generator: torch.Generator | None = None,
               fg: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Run Eq. 1 over inputs [B, T, N, E] with actions [B, T-1, A] (None iff T == 1).

        Spatial slots are seeded from the first frame's foreground fg [B, T, N] (:meth:`observe`).
        Returns {"slots" [B, T, K, D], "attn" [B, T, K, N], "priors" [B, T-1, K, D]}.
        """
        b, t = inputs.shape[:2]
        if t > 1 and (actions is None or actions.shape[:2] != (b, t - 1)):
            raise UsageError(f"a {t}-frame video needs actions [B, {t - 1}, A], got "
                             f"{None if actions is None else tuple(actions.shape)}")
        k = self.cfg.slots.num_slots if num_slots is None else int(num_slots)
        if self.spatial:
            if fg is None:
                raise UsageError("spatial slots need the foreground of the frames (observe()['fg'])")
            if k < 2:
                raise UsageError(f"spatial slots need K >= 2 (objects + the background slot), got {k}")
            state = self.slot_attention.initial_state(fg[:, 0], k, generator)
            first = self.slot_attention(inputs[:, 0], fg[:, 0], *state, iterations)
            return self._spatial_filter(inputs, fg, actions, first, iterations)
        prior = self.slot_attention.initial_slots(b, k, generator)
        slots, attns, priors = [], [], []
        for i in range(t):
            h, attn = self.slot_attention(inputs[:, i], prior, iterations)
            slots.append(h)
            attns.append(attn)
            if i + 1 < t:
                prior = self.dynamics(h, actions[:, i])
                priors.append(prior)
        empty = inputs.new_zeros(b, 0, k, self.cfg.slots.slot_dim)
        return {"slots": torch.stack(slots, 1), "attn": torch.stack(attns, 1),
                "priors": torch.stack(priors, 1) if priors else empty}

    def _spatial_filter(self, inputs: torch.Tensor, fg: torch.Tensor, actions: torch.Tensor | None, first: tuple,
                        iterations: int | None = None) -> dict[str, torch.Tensor]:
        """Eq. 1 for spatial slots from frame 0's posterior ``first`` = (u, p, sigma, attn).

        The prior of frame t+1 copies z (and the spread) and takes the position from the
        dynamics' ŝ_{t+1}; the background slot keeps its (unused) position.
        """
        t, dz = inputs.shape[1], self.cfg.slots.z_dim
        u, p, sigma, attn = first
        slots, attns, priors, sigmas = [], [], [], []
        for i in range(t):
            if i > 0:
                u, p, sigma, attn = self.slot_attention(inputs[:, i], fg[:, i], u, p, sigma, iterations)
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
        empty = inputs.new_zeros(inputs.shape[0], 0, *slots[0].shape[1:])
        return {"slots": torch.stack(slots, 1), "attn": torch.stack(attns, 1), "sigma": torch.stack(sigmas, 1),
                "priors": torch.stack(priors, 1) if priors else empty}

    def _spatial_losses(self, images: torch.Tensor, actions: torch.Tensor, consistency_weight: float,
                        independent: bool, track_weight: float, identity_weight: float,
                        identity_temperature: float) -> dict[str, torch.Tensor]:
        """Losses of spatial slots (see :meth:`losses`)."""
        b, t = images.shape[:2]
        k, dz = self.cfg.slots.num_slots, self.cfg.slots.z_dim
        x = self.prepare(images).flatten(0, 1)  # [M, 3, S, S]
        obs = self.observe(x)
        sa = self.slot_attention
        # every frame from its own seeds: how control encodes the current and the goal image
        ind = sa(obs["inputs"], obs["fg"], *sa.initial_state(obs["fg"], k))  # (u, p, sigma, attn) of [M, K, ...]
        if independent or t == 1:
            recon = self.decoder.loss(x, *ind, self.background)
            return {"recon": recon, "total": recon}
        ind = tuple(v.unflatten(0, (b, t)) for v in ind)
        out = self._spatial_filter(obs["inputs"].unflatten(0, (b, t)), obs["fg"].unflatten(0, (b, t)),
                                   actions.float(), tuple(v[:, 0] for v in ind))
        h, attn, priors = out["slots"], out["attn"], out["priors"]
        flat = lambda v: v.flatten(0, 1)  # noqa: E731
        recon = self.decoder.loss(x, flat(h[..., :dz]), flat(state_to_position(h[..., dz:])), flat(out["sigma"]),
                                  flat(attn), self.background)
        losses = {"recon": recon, "consistency": ((h[:, 1:] - priors) ** 2).sum(-1).mean()}
        # object slots, without the empty ones: [B, T-1, K-1]
        valid_t, valid_next = ~empty_slots(out["sigma"][:, :-1, :-1]), ~empty_slots(ind[2][:, 1:, :-1])
        match, valid = pair_slots(attn[:, :-1, :-1], ind[3][:, 1:, :-1], valid_t, valid_next)
        losses["track"] = track_loss(priors[:, :, :-1, dz:], position_to_state(ind[1][:, 1:, :-1]), match, valid)
        total = recon + consistency_weight * losses["consistency"] + track_weight * losses["track"]
        if identity_weight > 0:  # z of an object must find its own z after it moved
            losses["identity"] = identity_nce(h[:, :-1, :-1, :dz], ind[0][:, 1:, :-1], match, identity_temperature,
                                              valid, valid_next)
            total = total + identity_weight * losses["identity"]
        losses["total"] = total
        return losses

    # ---- training ------------------------------------------------------------------------
    def forward(self, images: torch.Tensor, actions: torch.Tensor, step: int, pred_weight: float = 0.0,
                consistency_weight: float = 1.0, independent: bool = False,
                identity_weight: float = 0.0, identity_temperature: float = 0.1,
                track_weight: float = 1.0) -> dict[str, torch.Tensor]:
        """Same as :meth:`losses` (``forward`` is what DistributedDataParallel wraps)."""
        return self.losses(images, actions, step, pred_weight, consistency_weight, independent, identity_weight,
                           identity_temperature, track_weight)

    def losses(self, images: torch.Tensor, actions: torch.Tensor, step: int, pred_weight: float = 0.0,
               consistency_weight: float = 1.0, independent: bool = False,
               identity_weight: float = 0.0, identity_temperature: float = 0.1,
               track_weight: float = 1.0) -> dict[str, torch.Tensor]:
        """images uint8 [B, T, H, W, 3], actions [B, T-1, A] -> named scalar losses with "total".

        With ``independent`` every frame starts from fresh Gaussian slots (no dynamics): the
        warm-up phase in which slot attention learns to segment before it learns to track.
        ``identity_weight`` > 0 adds :meth:`identity_loss` (after the warm-up only).

        Spatial slots (the ``cpu`` filter): the reconstruction of every filtered frame, the
        consistency term, and two terms from independent encodings of the frames (each from its
        own foreground seeds; no ground truth): ``track`` (weight ``track_weight``) trains the
        dynamics' ŝ_{t+1} toward the position of the slot of frame t+1 that attention overlap
        pairs with slot k of frame t, and ``identity`` an InfoNCE of z across those pairs.
        """
        if self.spatial:
            return self._spatial_losses(images, actions, consistency_weight, independent, track_weight,
                                        identity_weight, identity_temperature)
        b, t = images.shape[:2]
        x = self.prepare(images).flatten(0, 1)  # [M, 3, S, S]
        obs = self.observe(x, step)
        if independent:
            out = self.filter(obs["inputs"].unsqueeze(1))
            out = {k: v.reshape(b, t, *v.shape[2:]) for k, v in out.items() if k != "priors"}
            out["priors"] = out["slots"][:, :0]
            t_eff = 1
        else:
            out = self.filter(obs["inputs"].unflatten(0, (b, t)), actions.float())
            t_eff = t
        slots, priors = out["slots"], out["priors"]
        target = obs["target"]
        losses = {"recon": self.decoder.loss(target, slots.flatten(0, 1), out["attn"].flatten(0, 1))}
        total = losses["recon"]
        if "dvae_mse" in obs:
            losses["dvae_mse"] = obs["dvae_mse"]
            total = total + obs["dvae_mse"]
        if t_eff > 1:
            losses["consistency"] = ((slots[:, 1:] - priors) ** 2).sum(-1).mean()
            total = total + consistency_weight * losses["consistency"]
            if pred_weight > 0:
                later = target.unflatten(0, (b, t))[:, 1:].flatten(0, 1)
                losses["pred"] = self.decoder.loss(later, priors.flatten(0, 1))
                total = total + pred_weight * losses["pred"]
            if identity_weight > 0:
                losses["identity"] = self.identity_loss(obs["inputs"].unflatten(0, (b, t))[:, -1],
                                                        slots[:, 0], out["attn"][:, -1], identity_temperature)
                total = total + identity_weight * losses["identity"]
        losses["total"] = total
        return losses

    def identity_loss(self, last_inputs: torch.Tensor, first_slots: torch.Tensor,
                      last_attn: torch.Tensor, temperature: float = 0.1) -> torch.Tensor:
        """Alg. 2's align, trained (:func:`ha_perception.identity.identity_loss`): z from fresh slots on the
        last frame must name frame 0's objects. last_inputs [B, N, E], first_slots [B, K, D], last_attn [B, K, N]."""
        return identity_loss(self.slot_attention, self.cfg.slots.z_dim, last_inputs, first_slots, last_attn,
                             temperature)

    def param_groups(self, lr: float, dvae_lr: float) -> list[dict]:
        """Adam groups: the dVAE at its own lr without warmup (Table 5), the rest at ``lr``."""
        dvae = [p for n, p in self.named_parameters() if n.startswith("dvae.")]
        rest = [p for n, p in self.named_parameters() if not n.startswith("dvae.")]
        groups = [{"params": rest, "lr": lr, "name": "main", "warmup": True}]
        if dvae:
            groups.append({"params": dvae, "lr": dvae_lr, "name": "dvae", "warmup": False})
        return groups
