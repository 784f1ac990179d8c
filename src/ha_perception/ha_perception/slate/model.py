"""SLATE's filter, the ``paper`` preset (§2.1, Table 5): dVAE tokens, slot attention with
Gaussian initial slots, an autoregressive transformer decoder over the tokens.

Shapes as in :mod:`ha_perception.core.slot_filter` (V dVAE vocabulary).

Initial slots: ĥ_0 ~ N(μ, σ²) i.i.d. Losses over whole videos (App. B.1): the dVAE's pixel MSE
(only it trains the dVAE), the token cross-entropy of the decoder on every posterior h_t, the
same on every prior ĥ_{t+1} weighted by ``weights.pred``, and the consistency term
Σ_d (h_{t+1} − ĥ_{t+1})² weighted by ``weights.consistency``, which trains the dynamics toward
what slot attention then infers and keeps z steady along a video. Beyond the paper, an optional
identity term (``weights.identity``, :meth:`Slate.identity_loss`) trains z for Alg. 2's align.
"""
from __future__ import annotations

import torch

from ..core.dynamics import Dynamics
from ..core.slot_attention import SlotAttention
from ..core.slot_filter import LossWeights, SlotFilter, consistency_loss, input_mlp
from .config import SlateConfig
from .decoder import TokenEmbedding, TransformerDecoder
from .dvae import DVAE
from .identity import identity_loss

__all__ = ["Slate"]


class Slate(SlotFilter):
    """dSLATE as the paper builds it: SLATE (dVAE + transformer decoder) and the dynamics."""

    def __init__(self, cfg: SlateConfig) -> None:
        super().__init__()
        self.cfg = cfg
        e, sc = cfg.token_dim, cfg.slots
        self.dvae = DVAE(cfg.dvae)
        self.embedding = TokenEmbedding(cfg.dvae.vocab_size, e, cfg.num_tokens, cfg.dropout)
        self.input_mlp = input_mlp(e)
        self.slot_attention = SlotAttention(sc, e)
        self.decoder = TransformerDecoder(cfg.decoder, self.embedding, sc.slot_dim,
                                          cfg.dvae.vocab_size)
        self.dynamics = Dynamics(cfg.dynamics, sc.z_dim, sc.s_dim)

    def observe(self, x: torch.Tensor, step: int = 0, path=None) -> dict[str, torch.Tensor]:
        """Frames x [M, 3, S, S] -> {"inputs" [M, N, E], "target" [M, N], "dvae_mse" []}.

        The target is the dVAE's hard token ids (detached), sampled at temperature τ(step)
        while training. ``path`` is not used (SLATE has one arithmetic).
        """
        d = self.dvae(x, self.cfg.dvae.tau(step), sample=self.training)
        ids = d["ids"]
        return {"target": ids, "dvae_mse": d["mse"], "inputs": self.input_mlp(self.embedding(ids))}

    def run_filter(self, inputs: torch.Tensor, actions: torch.Tensor | None, num_slots: int,
                   iterations: int | None, generator: torch.Generator | None,
                   fg: torch.Tensor | None = None, path=None) -> dict[str, torch.Tensor]:
        """Eq. 1 from Gaussian initial slots; ``fg`` is not used, nor ``path`` (SLATE has one
        arithmetic, :meth:`inference_path` is None)."""
        prior = self.slot_attention.initial_slots(inputs.shape[0], num_slots, generator)
        slots, attns, priors = [], [], []
        for i in range(inputs.shape[1]):
            h, attn = self.slot_attention(inputs[:, i], prior, iterations)
            slots.append(h)
            attns.append(attn)
            if i + 1 < inputs.shape[1]:
                prior = self.dynamics(h, actions[:, i])
                priors.append(prior)
        return self.stack(slots, attns, priors)

    def losses(self, images: torch.Tensor, actions: torch.Tensor, step: int, *,
               weights: LossWeights = LossWeights(),
               independent: bool = False) -> dict[str, torch.Tensor]:
        """images uint8 [B, T, H, W, 3], actions [B, T-1, A] -> named scalar losses with "total".

        "recon" and "dvae_mse" always; "consistency", and "pred" and "identity" where their
        weights are > 0, on videos of more than one frame unless ``independent``.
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
        recon = self.decoder.loss(target, slots.flatten(0, 1), out["attn"].flatten(0, 1))
        losses = {"recon": recon, "dvae_mse": obs["dvae_mse"]}
        total = losses["recon"] + obs["dvae_mse"]
        if t_eff > 1:
            losses["consistency"] = consistency_loss(slots, priors)
            total = total + weights.consistency * losses["consistency"]
            if weights.pred > 0:
                later = target.unflatten(0, (b, t))[:, 1:].flatten(0, 1)
                losses["pred"] = self.decoder.loss(later, priors.flatten(0, 1))
                total = total + weights.pred * losses["pred"]
            if weights.identity > 0:
                losses["identity"] = self.identity_loss(
                    obs["inputs"].unflatten(0, (b, t))[:, -1], slots[:, 0], out["attn"][:, -1],
                    weights.identity_temperature)
                total = total + weights.identity * losses["identity"]
        losses["total"] = total
        return losses

    def identity_loss(self, last_inputs: torch.Tensor, first_slots: torch.Tensor,
                      last_attn: torch.Tensor, temperature: float = 0.1) -> torch.Tensor:
        """Alg. 2's align, trained (:func:`.identity.identity_loss`): z from fresh slots on the
        last frame must name frame 0's objects.

        last_inputs [B, N, E], first_slots [B, K, D], last_attn [B, K, N] -> [].
        """
        return identity_loss(self.slot_attention, self.cfg.slots.z_dim, last_inputs, first_slots,
                             last_attn, temperature)
