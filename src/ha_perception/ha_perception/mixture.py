"""Spatial-broadcast mixture decoder: the ``cpu`` configuration's slot decoder (paper §2.1).

Shapes:
    B   batch
    K   slots
    D   slot width
    G   token grid side, N = G * G tokens
    P   patch side in pixels (image side / G)
    V   vocabulary size (token target)

Every slot is broadcast to every token position, given a soft positional embedding, and
decoded by the same small network (a per-position MLP, or 3x3 convolutions over the grid) into
a prediction plus an alpha logit; a softmax over
slots turns the alphas into masks that mix the per-slot predictions. The paper notes its
contribution is invariant to how the Level-1 filter is implemented (§2.1): on a 2-core CPU this
decoder segments within minutes where SLATE's autoregressive decoder does not (see
docs/notes on SLATE), so the ``cpu`` configuration uses it while ``paper`` keeps SLATE's.

Mixture weights (``mask``):
    "decoder":   softmax over slots of the decoder's alpha logits (spatial broadcast).
    "attention": softmax over slots of log attn + alpha, i.e. slot attention's own masks,
                 refined within each token by the decoder. Slot attention is the E-step of a
                 mixture model (Chang et al., cited in §2.1); reconstructing through its masks
                 gives each token's assignment a direct gradient, so the slots break symmetry
                 in hundreds of steps rather than thousands, and it trains attn, which HA uses
                 as the block tasks' state (Table 6).

Position-free components (``position=False``, with ``mask="attention"``): each slot decodes
to one appearance (a P x P patch and a mixing logit) shared by all tokens, and slot attention
decides where it applies. One slot can then no longer paint the whole scene, which is the
degenerate optimum of a position-aware decoder mixed through the attention: every distinct
appearance needs its own slot, as in a Gaussian mixture (the filter view of §2.1).

Targets:
    "pixels": each position predicts its P x P RGB patch and P x P alphas (masks at pixel
              resolution, P = out_patch, the frame area-resampled to G * P); loss = squared
              error summed per image.
    "tokens": each position predicts V token logits and one alpha (a mixture of categoricals
              over dVAE tokens); loss = token cross-entropy summed per image.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ha_msgs_py.errors import UsageError

__all__ = ["MixtureDecoder", "MixtureDecoderConfig", "SoftPosition"]


class SoftPosition(nn.Module):
    """Soft position embedding: a linear map of each token's (x, y, 1 - x, 1 - y) -> [N, width].

    Unlike a learned table, nearby tokens start with nearby embeddings, so a decoder learns
    "a square at this place" from a few examples (Locatello et al.'s spatial broadcast).
    """

    def __init__(self, grid: int, width: int) -> None:
        super().__init__()
        lin = torch.linspace(0.0, 1.0, grid)
        y, x = torch.meshgrid(lin, lin, indexing="ij")
        coords = torch.stack([x, y, 1 - x, 1 - y], dim=-1).reshape(grid * grid, 4)
        self.register_buffer("coords", coords, persistent=False)
        self.proj = nn.Linear(4, width)

    def forward(self) -> torch.Tensor:
        return self.proj(self.coords)


@dataclass(frozen=True)
class MixtureDecoderConfig:
    """``layers`` hidden layers of width ``hidden`` (1x1 = per-position MLP, or k x k convs)."""

    hidden: int = 128
    layers: int = 3
    kernel: int = 1  #: 1: a per-position MLP; 3: 3x3 convolutions over the grid (local context)
    target: str = "pixels"  #: "pixels" or "tokens"
    mask: str = "decoder"  #: mixture weights: "decoder" alphas, or "attention" (SA masks x alphas)
    position: bool = True  #: broadcast with positions; False: one appearance per slot (see below)
    out_patch: int = 0  #: pixels per token side of the reconstruction target; 0: the model's patch
    kind: str = "mixture"

    def __post_init__(self) -> None:
        if not self.position and (self.kernel != 1 or self.mask != "attention"):
            raise UsageError("a position-free mixture needs kernel=1 and mask='attention'")
        if self.kernel not in (1, 3, 5):
            raise UsageError(f"mixture kernel must be 1, 3 or 5, got {self.kernel}")
        if self.mask not in ("decoder", "attention"):
            raise UsageError(f"mixture mask must be 'decoder' or 'attention', got {self.mask!r}")
        if self.target not in ("pixels", "tokens"):
            raise UsageError(f"mixture target must be 'pixels' or 'tokens', got {self.target!r}")


class MixtureDecoder(nn.Module):
    """Decode slots [B, K, D] into a mixture over the token grid."""

    def __init__(self, cfg: MixtureDecoderConfig, slot_dim: int, grid: int, patch: int,
                 vocab_size: int = 0, channels: int = 3) -> None:
        super().__init__()
        patch = cfg.out_patch or patch  # a coarser target than the input is cheaper to decode
        self.cfg, self.grid, self.patch, self.channels = cfg, grid, patch, channels
        if cfg.target == "pixels":
            self.out_dim, self.alpha_dim = patch * patch * channels, patch * patch
        else:
            if vocab_size < 2:
                raise UsageError("a token target needs the dVAE vocabulary size")
            self.out_dim, self.alpha_dim = vocab_size, 1
        self.slot_proj = nn.Linear(slot_dim, cfg.hidden)
        self.pos = SoftPosition(grid, cfg.hidden) if cfg.position else None
        layers: list[nn.Module] = []
        for _ in range(cfg.layers):
            layers += [nn.ReLU(), nn.Conv2d(cfg.hidden, cfg.hidden, cfg.kernel, padding=cfg.kernel // 2)]
        layers += [nn.ReLU(), nn.Conv2d(cfg.hidden, self.out_dim + self.alpha_dim, 1)]
        self.net = nn.Sequential(*layers)

    def forward(self, slots: torch.Tensor, attn: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """slots [B, K, D] (+ attn [B, K, N]) -> (values [B, K, N, out], log-masks [B, K, N, alpha]).

        The masks sum to 1 over K. With ``mask="attention"`` and ``attn`` given, the mixture
        weights are the slot-attention masks refined by the decoder's alphas.
        """
        b, k, _ = slots.shape
        g = self.grid
        if self.cfg.position:
            x = self.slot_proj(slots).unsqueeze(2) + self.pos()  # [B, K, N, hidden]
            x = x.reshape(b * k, g, g, -1).permute(0, 3, 1, 2)  # [B*K, hidden, G, G]
            out = self.net(x).flatten(2).transpose(1, 2).reshape(b, k, g * g, -1)
        else:  # the same output at every token: decode once per slot, then broadcast
            x = self.slot_proj(slots).reshape(b * k, -1, 1, 1)
            out = self.net(x).reshape(b, k, 1, -1).expand(b, k, g * g, -1)
        values, alpha = out.split([self.out_dim, self.alpha_dim], dim=-1)
        if self.cfg.mask == "attention" and attn is not None:
            alpha = alpha + attn.clamp_min(1e-6).log().unsqueeze(-1)
        return values, alpha.log_softmax(dim=1)

    def reconstruct(self, slots: torch.Tensor, attn: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Pixel target only: (image [B, C, H, W], masks [B, K, H, W])."""
        values, log_masks = self(slots, attn)
        masks = log_masks.exp()
        b, k, n, _ = values.shape
        p, g, c = self.patch, self.grid, self.channels
        mixed = (values.view(b, k, n, p * p, c) * masks.unsqueeze(-1)).sum(1)  # [B, N, P*P, C]
        image = mixed.view(b, g, g, p, p, c).permute(0, 5, 1, 3, 2, 4).reshape(b, c, g * p, g * p)
        full_masks = masks.view(b, k, g, g, p, p).permute(0, 1, 2, 4, 3, 5).reshape(b, k, g * p, g * p)
        return image, full_masks

    def loss(self, target: torch.Tensor, slots: torch.Tensor, attn: torch.Tensor | None = None) -> torch.Tensor:
        """Summed per image, averaged over images.

        target: images [B, C, H, W] in [0, 1] ("pixels") or token ids [B, N] ("tokens").
        """
        if self.cfg.target == "pixels":
            image, _ = self.reconstruct(slots, attn)
            if target.shape[-1] != image.shape[-1]:
                target = F.interpolate(target, size=image.shape[-2:], mode="area")
            return ((image - target) ** 2).sum(dim=(1, 2, 3)).mean()
        values, log_masks = self(slots, attn)  # [B, K, N, V], [B, K, N, 1]
        log_p = F.log_softmax(values, dim=-1)
        picked = log_p.gather(-1, target[:, None, :, None].expand(-1, values.shape[1], -1, 1))
        log_mix = torch.logsumexp(picked + log_masks, dim=1)  # [B, N, 1]
        return -log_mix.sum(dim=(1, 2)).mean()
