"""SLATE's discrete VAE: image -> grid of discrete tokens (paper App. B.1, Table 5 "Discrete VAE").

Shapes:
    B   batch
    C   image channels (3)
    H,W image side
    G   token grid side, H / 4
    N   tokens, G * G
    V   vocabulary size

The encoder is a 4x4 stride-4 patch convolution followed by 1x1 convolutions, so a token sees
exactly its own 4x4 patch. The decoder receives the *soft* Gumbel sample (it is the only path
that trains the dVAE, through the pixel MSE); the rest of dSLATE receives hard tokens, detached.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["DVAE", "DVAEConfig", "cosine_anneal", "gumbel_tokens"]


@dataclass(frozen=True)
class DVAEConfig:
    """Discrete VAE hyperparameters (Table 5)."""

    vocab_size: int = 4096  #: V
    hidden: int = 64  #: channel width of every conv block
    tau_start: float = 1.0  #: Gumbel-softmax temperature at step 0
    tau_end: float = 0.1  #: temperature after the cooldown
    tau_steps: int = 30000  #: cosine cooldown length ("Temp. Cooldown Steps")
    lr: float = 3e-4  #: dVAE learning rate, no warmup

    def tau(self, step: int) -> float:
        """Temperature at ``step`` (cosine cooldown, Table 5)."""
        return cosine_anneal(step, self.tau_start, self.tau_end, self.tau_steps)


def cosine_anneal(step: int, start: float, end: float, steps: int) -> float:
    """``start`` -> ``end`` along half a cosine over ``steps`` steps, then ``end``."""
    if steps <= 0 or step >= steps:
        return float(end)
    return float(end + 0.5 * (start - end) * (1.0 + math.cos(math.pi * step / steps)))


def _block(c_in: int, c_out: int, kernel: int, stride: int = 1) -> nn.Sequential:
    """Conv (no bias) -> GroupNorm(1 group) -> ReLU, SLATE's conv block."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride=stride,
                  padding=(kernel - 1) // 2 if stride == 1 else 0, bias=False),
        nn.GroupNorm(1, c_out),
        nn.ReLU(),
    )


def gumbel_tokens(log_probs: torch.Tensor, tau: float,
                  sample: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Soft sample and hard token ids from ``log_probs`` [B, V, G, G].

    Returns (soft [B, V, G, G], ids [B, G, G] long). With ``sample`` the hard ids are the argmax of
    the same Gumbel-perturbed logits as the soft sample (a hard Gumbel sample); without it, the
    argmax of the logits (evaluation).
    """
    if sample:
        gumbel = -torch.empty_like(log_probs).exponential_().log()
        perturbed = log_probs + gumbel
    else:
        perturbed = log_probs
    soft = F.softmax(perturbed / tau, dim=1)
    return soft, perturbed.argmax(dim=1).detach()


class DVAE(nn.Module):
    """Encoder to per-token vocabulary logits and decoder from (soft) one-hot grids to pixels."""

    def __init__(self, cfg: DVAEConfig, channels: int = 3) -> None:
        super().__init__()
        self.cfg = cfg
        h, v = cfg.hidden, cfg.vocab_size
        self.encoder = nn.Sequential(
            _block(channels, h, 4, stride=4),
            *[_block(h, h, 1) for _ in range(6)],
            nn.Conv2d(h, v, 1),
        )
        self.decoder = nn.Sequential(
            _block(v, h, 1),
            _block(h, h, 3),
            _block(h, h, 1),
            _block(h, h * 4, 1),
            nn.PixelShuffle(2),
            _block(h, h, 3),
            _block(h, h, 1),
            _block(h, h * 4, 1),
            nn.PixelShuffle(2),
            nn.Conv2d(h, channels, 1),
        )

    def log_probs(self, images: torch.Tensor) -> torch.Tensor:
        """images [B, C, H, W] in [0, 1] -> log-probabilities [B, V, G, G]."""
        return F.log_softmax(self.encoder(images), dim=1)

    def decode(self, one_hot: torch.Tensor) -> torch.Tensor:
        """(soft) one-hot grid [B, V, G, G] -> images [B, C, H, W]."""
        return self.decoder(one_hot)

    def forward(self, images: torch.Tensor, tau: float,
                sample: bool = True) -> dict[str, torch.Tensor]:
        """Tokenise and reconstruct: {"ids" [B, N] long, "recon" [B, C, H, W], "mse" [] per
        image}."""
        soft, ids = gumbel_tokens(self.log_probs(images), tau, sample)
        recon = self.decode(soft)
        mse = ((recon - images) ** 2).sum(dim=(1, 2, 3)).mean()
        return {"ids": ids.flatten(1), "recon": recon, "mse": mse}
