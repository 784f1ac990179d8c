"""The small CNN encoder of spatial slots (:class:`.model.SpatialSlots`)."""
from __future__ import annotations

import torch
from torch import nn

from .config import SpatialSlotsConfig

__all__ = ["ConvEncoder"]


class ConvEncoder(nn.Module):
    """Convs of side ``conv_kernel``: one at full resolution, one stride-2 conv per halving down to
    the token grid, then ``conv_layers`` more on the grid (the slot-attention autoencoder's CNN,
    made small). No position embedding is added, so that no feature tells where it is (the slot
    vector of spatial slots stays position-invariant)."""

    def __init__(self, cfg: SpatialSlotsConfig, channels: int = 3) -> None:
        super().__init__()
        h, kern = cfg.conv_hidden, cfg.conv_kernel
        pad = kern // 2
        layers: list[nn.Module] = [nn.Conv2d(channels, h, kern, padding=pad), nn.ReLU()]
        for _ in range(cfg.patch.bit_length() - 1):  # log2(patch) halvings
            layers += [nn.Conv2d(h, h, kern, stride=2, padding=pad), nn.ReLU()]
        for _ in range(cfg.conv_layers):
            layers += [nn.Conv2d(h, h, kern, padding=pad), nn.ReLU()]
        layers.append(nn.Conv2d(h, cfg.token_dim, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images [M, C, S, S] -> features [M, N, E], in the default layout (training's)."""
        return self.net(images).flatten(2).transpose(1, 2)

    def channels_last(self, images: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` with the convs run channels-last, oneDNN's own layout on a CPU, whose
        memory already is [M, N, E]: the inference path's (faster, equal up to float rounding)."""
        out = self.net(images.contiguous(memory_format=torch.channels_last))
        return out.permute(0, 2, 3, 1).flatten(1, 2)
