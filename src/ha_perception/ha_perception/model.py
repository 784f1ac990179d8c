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

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .config import ModelConfig
from .decoder import TokenEmbedding, TransformerDecoder
from .dvae import DVAE
from .dynamics import Dynamics
from .mixture import MixtureDecoder, SoftPosition
from .slot_attention import SlotAttention

__all__ = ["DSlate", "ConvEncoder"]


class ConvEncoder(nn.Module):
    """5x5 convs: one at full resolution, one stride-2 conv per halving down to the token grid,
    then ``conv_layers`` more on the grid (the slot-attention autoencoder's CNN, made small)."""

    def __init__(self, cfg: ModelConfig, channels: int = 3) -> None:
        super().__init__()
        h = cfg.conv_hidden
        layers: list[nn.Module] = [nn.Conv2d(channels, h, 5, padding=2), nn.ReLU()]
        for _ in range(cfg.patch.bit_length() - 1):  # log2(patch) halvings
            layers += [nn.Conv2d(h, h, 5, stride=2, padding=2), nn.ReLU()]
        for _ in range(cfg.conv_layers):
            layers += [nn.Conv2d(h, h, 5, padding=2), nn.ReLU()]
        layers.append(nn.Conv2d(h, cfg.token_dim, 1))
        self.net = nn.Sequential(*layers)
        self.pos = SoftPosition(cfg.grid, cfg.token_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images [M, C, S, S] -> features [M, N, E]."""
        return self.net(images).flatten(2).transpose(1, 2) + self.pos()


class DSlate(nn.Module):
    """The Level-1 model: images (+ actions) -> entities h = (z, s) and their masks."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        e, sc = cfg.token_dim, cfg.slots
        if cfg.uses_dvae:
            self.dvae = DVAE(cfg.dvae)
            self.embedding = TokenEmbedding(cfg.dvae.vocab_size, e, cfg.num_tokens, cfg.dropout)
        else:
            self.conv = ConvEncoder(cfg)
        self.input_mlp = nn.Sequential(nn.LayerNorm(e), nn.Linear(e, e), nn.ReLU(), nn.Linear(e, e))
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
        lead = images.shape[:-3]
        x = images.reshape(-1, *images.shape[-3:]).permute(0, 3, 1, 2).float().div(255.0)
        s = self.cfg.image_size
        if x.shape[-2:] != (s, s):
            x = F.interpolate(x, size=(s, s), mode="bilinear", antialias=True, align_corners=False)
        return x.reshape(*lead, 3, s, s)

    def observe(self, x: torch.Tensor, step: int = 0) -> dict[str, torch.Tensor]:
        """Frames x [M, 3, S, S] -> {"inputs" [M, N, E], "target", and "dvae_mse" [] with a dVAE}.

        The target is what the decoder reconstructs: hard token ids [M, N] (detached) or the frames.
        """
        out: dict[str, torch.Tensor] = {}
        if self.cfg.uses_dvae:
            d = self.dvae(x, self.cfg.dvae.tau(step), sample=self.training)
            ids = d["ids"]
            out.update(target=ids, dvae_mse=d["mse"], inputs=self.embedding(ids))
        else:
            out.update(target=x, inputs=self.conv(x))
        out["inputs"] = self.input_mlp(out["inputs"])
        return out

    # ---- the filter (Eq. 1) --------------------------------------------------------------
    def filter(self, inputs: torch.Tensor, actions: torch.Tensor | None = None, num_slots: int | None = None,
               iterations: int | None = None, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Run Eq. 1 over inputs [B, T, N, E] with actions [B, T-1, A] (None iff T == 1).

        Returns {"slots" [B, T, K, D], "attn" [B, T, K, N], "priors" [B, T-1, K, D]}.
        """
        b, t = inputs.shape[:2]
        if t > 1 and (actions is None or actions.shape[:2] != (b, t - 1)):
            raise ValueError(f"a {t}-frame video needs actions [B, {t - 1}, A], got "
                             f"{None if actions is None else tuple(actions.shape)}")
        k = self.cfg.slots.num_slots if num_slots is None else int(num_slots)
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

    # ---- training ------------------------------------------------------------------------
    def forward(self, images: torch.Tensor, actions: torch.Tensor, step: int, pred_weight: float = 0.0,
                consistency_weight: float = 1.0, independent: bool = False,
                identity_weight: float = 0.0, identity_temperature: float = 0.1) -> dict[str, torch.Tensor]:
        """Same as :meth:`losses` (``forward`` is what DistributedDataParallel wraps)."""
        return self.losses(images, actions, step, pred_weight, consistency_weight, independent, identity_weight,
                           identity_temperature)

    def losses(self, images: torch.Tensor, actions: torch.Tensor, step: int, pred_weight: float = 0.0,
               consistency_weight: float = 1.0, independent: bool = False,
               identity_weight: float = 0.0, identity_temperature: float = 0.1) -> dict[str, torch.Tensor]:
        """images uint8 [B, T, H, W, 3], actions [B, T-1, A] -> named scalar losses with "total".

        With ``independent`` every frame starts from fresh Gaussian slots (no dynamics): the
        warm-up phase in which slot attention learns to segment before it learns to track.
        ``identity_weight`` > 0 adds :meth:`identity_loss` (after the warm-up only).
        """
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
        """Alg. 2's align, trained: z from fresh slots on the last frame must name frame 0's objects.

        The filter keeps slot k on one object along the video, so it says which object each
        slot of an independent encoding of the last frame is (Hungarian on attention overlap
        with the filter's last-frame slots). Objects have moved since frame 0, so a softmax over
        -||z_i - z_j^0||² / temperature toward the filter's slot j (InfoNCE over the K slots)
        pushes z to carry what stays the same: the identity that current-to-goal alignment needs.
        The temperature matters: z of distinct objects lie ~0.35 apart, so -d² alone gives
        near-uniform logits (the loss then stayed at chance in a 20-minute run).
        last_inputs [B, N, E], first_slots [B, K, D], last_attn [B, K, N] -> scalar.
        """
        from scipy.optimize import linear_sum_assignment

        b, k = first_slots.shape[:2]
        dz = self.cfg.slots.z_dim
        fresh, attn = self.slot_attention(last_inputs, self.slot_attention.initial_slots(b, k).to(last_inputs))
        with torch.no_grad():
            overlap = torch.einsum("bkn,bjn->bkj", attn, last_attn).float().cpu().numpy()
        target = torch.as_tensor(np.stack([linear_sum_assignment(-o)[1] for o in overlap]),
                                 device=last_inputs.device)  # [B, K]: fresh slot i is the filter's slot target[i]
        with torch.autocast(device_type=last_inputs.device.type, enabled=False):
            d = torch.cdist(fresh[..., :dz].float(), first_slots[..., :dz].float()) ** 2  # [B, K, K]
            return F.cross_entropy(-d.flatten(0, 1) / temperature, target.flatten())

    def param_groups(self, lr: float, dvae_lr: float) -> list[dict]:
        """Adam groups: the dVAE at its own lr without warmup (Table 5), the rest at ``lr``."""
        dvae = [p for n, p in self.named_parameters() if n.startswith("dvae.")]
        rest = [p for n, p in self.named_parameters() if not n.startswith("dvae.")]
        groups = [{"params": rest, "lr": lr, "name": "main", "warmup": True}]
        if dvae:
            groups.append({"params": dvae, "lr": dvae_lr, "name": "dvae", "warmup": False})
        return groups
