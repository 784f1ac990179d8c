"""The spatial slots' decoder (:mod:`.attention`): each object slot paints its tokens from z and
the slot-relative coordinates, the background slot paints the median background."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .attention import REL_RANGE, grid_coords

__all__ = ["RelativeDecoderConfig", "RelativeDecoder"]


@dataclass(frozen=True)
class RelativeDecoderConfig:
    """:class:`RelativeDecoder`: ``layers`` hidden layers of width ``hidden`` per token."""

    hidden: int = 64
    layers: int = 2


class RelativeDecoder(nn.Module):
    """Spatial-broadcast decoder in slot-relative coordinates, mixed through slot attention's
    masks.

    Each object slot decodes, at every token, its P x P RGB patch from ``proj(u) + pos((x - p) /
    sigma)``; the background slot's RGB is the median background. The mixture weights are slot
    attention's masks, so the reconstruction trains them directly (the E-step of the mixture).
    With P > 1 each slot also decodes P x P alpha logits, and the weights become
    softmax_k(log attn_k + alpha_k): attention says which slot owns a token, the decoder shapes
    the mask inside it. Loss: squared error summed per image.
    """

    def __init__(self, slot_dim: int, hidden: int, layers: int, grid: int, patch: int,
                 channels: int = 3) -> None:
        super().__init__()
        self.grid, self.patch, self.channels = grid, patch, channels
        self.out_dim, self.alpha_dim = (patch * patch * channels,
                                        (patch * patch if patch > 1 else 0))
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
        rel = ((self.coords[None, None]
                - p[:, obj, None]) / sigma[:, obj, None]).clamp(-REL_RANGE, REL_RANGE)
        out = self.net(self.slot_proj(u[:, obj]).unsqueeze(2) + self.pos(rel))
        values, alpha = out.split([self.out_dim, self.alpha_dim], dim=-1)
        values = torch.sigmoid(values)
        g, pp, c = self.grid, self.patch, self.channels
        bg = background.reshape(c, g, pp, g, pp).permute(1, 3, 2, 4, 0).reshape(
            1, 1, g * g, pp * pp * c)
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
        image = mixed.view(b, g, g, pp, pp, c).permute(0, 5, 1, 3, 2, 4).reshape(
            b, c, g * pp, g * pp)
        full = masks.reshape(b, k, g, g, pp, pp).permute(0, 1, 2, 4, 3, 5).reshape(
            b, k, g * pp, g * pp)
        return image, full

    def loss(self, target, u, p, sigma, attn, background) -> torch.Tensor:
        image, _ = self.reconstruct(u, p, sigma, attn, background)
        return ((image - target) ** 2).sum(dim=(1, 2, 3)).mean()
