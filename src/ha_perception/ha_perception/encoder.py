"""dSLATE's image side before slot attention: images to the model's size, and the small CNN
encoder of spatial slots."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .spatial_config import SpatialSlotsConfig

__all__ = ["ConvEncoder", "prepare_images"]


def prepare_images(images: torch.Tensor, size: int) -> torch.Tensor:
    """uint8 images [..., H, W, 3] -> float [..., 3, S, S] in [0, 1] at side ``size``.

    An integer downscale averages whole pixel blocks, so that object edges stay where the camera
    put them (a wider antialiasing kernel smears them over the next token).
    """
    lead = images.shape[:-3]
    x = images.reshape(-1, *images.shape[-3:]).permute(0, 3, 1, 2).float().div(255.0)
    s = int(size)
    if x.shape[-2:] != (s, s):
        exact = x.shape[-1] % s == 0 and x.shape[-2] % s == 0
        x = (F.interpolate(x, size=(s, s), mode="area") if exact else
             F.interpolate(x, size=(s, s), mode="bilinear", antialias=True, align_corners=False))
    return x.reshape(*lead, 3, s, s)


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
