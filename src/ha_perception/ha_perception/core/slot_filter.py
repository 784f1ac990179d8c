"""What dSLATE's two models share: the filter of Eq. 1 and its public interface.

Shapes:
    B   videos in a batch, T frames per video, M = B * T images
    H,W input image side; S model image side (config.image_size)
    N   tokens (G * G, G = S / patch), E token width
    K   slots, D = Dz + Ds slot width (h^k = (z^k, s^k))
    A   action width (6)

The filter (Eq. 1):  h_0 = SA(ĥ_0, o_0);
                     ĥ_{t+1} = [z_t, ŝ_{t+1}],  ŝ_{t+1} = TD(s_t, [s_t, a_t]);
                     h_{t+1} = SA(ĥ_{t+1}, o_{t+1}).
Starting frame t+1 from the prediction keeps slot k on the same object over time, which
``isolate`` (Alg. 1) relies on. :class:`ha_perception.slate.model.Slate` and
:class:`ha_perception.spatial.model.SpatialSlots`
fill in how frames become tokens (:meth:`SlotFilter.observe`), how slots start and are inferred
(:meth:`SlotFilter.run_filter`) and what is reconstructed (:meth:`SlotFilter.losses`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ha_msgs_py.errors import UsageError

from .config import ModelConfig

__all__ = ["LossWeights", "SlotFilter", "consistency_loss", "input_mlp", "prepare_images"]


@dataclass(frozen=True)
class LossWeights:
    """The weights of the loss terms (App. B.1; :meth:`SlotFilter.losses`).

    The defaults are the paper's losses without the prediction term. ``identity`` and ``track``
    are this project's additions; ``pred`` and ``identity`` at 0 are not computed, and ``track``
    weighs a term of spatial slots only.
    """

    pred: float = 0.0  #: decoder loss on the dynamics' priors ĥ_{t+1}
    consistency: float = 1.0  #: Σ (h_{t+1} − ĥ_{t+1})²
    identity: float = 0.0  #: InfoNCE of z across frames (Alg. 2's align, trained)
    identity_temperature: float = 0.1  #: its logits are -||z_i - z_j||² / temperature
    track: float = 1.0  #: spatial slots: the dynamics' ŝ toward the paired slot of the next frame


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


def input_mlp(width: int) -> nn.Module:
    """The MLP between the tokens and slot attention (LayerNorm, then two layers of ``width``)."""
    return nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width), nn.ReLU(),
                         nn.Linear(width, width))


def consistency_loss(slots: torch.Tensor, priors: torch.Tensor) -> torch.Tensor:
    """Σ_d (h_{t+1} − ĥ_{t+1})², averaged: slots [B, T, K, D], priors [B, T-1, K, D] -> []."""
    return ((slots[:, 1:] - priors) ** 2).sum(-1).mean()


class SlotFilter(nn.Module):
    """The Level-1 model: images (+ actions) -> entities h = (z, s) and their masks.

    Subclasses build ``self.dynamics`` (the transformer dynamics TD, with z copied) and their
    encoder, slot attention and decoder, and implement :meth:`observe`, :meth:`run_filter` and
    :meth:`losses`.
    """

    cfg: ModelConfig
    dynamics: nn.Module

    # ---- observation side ----------------------------------------------------------------
    def prepare(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 images [..., H, W, 3] -> float [..., 3, S, S] in [0, 1] at the model's size."""
        return prepare_images(images, self.cfg.image_size)

    def observe(self, x: torch.Tensor, step: int = 0, path=None) -> dict[str, torch.Tensor]:
        """Frames x [M, 3, S, S] -> {"inputs" [M, N, E], "target", ...} (see the subclasses)."""
        raise NotImplementedError

    def inference_path(self, fixed_shapes: bool = False):
        """The arithmetic an inference encode runs (:class:`ha_perception.api.Encoder`), passed to
        :meth:`encode` as ``path``; None: the training arithmetic, without autograd. With
        ``fixed_shapes``, one whose shapes the input's alone decide (what ``torch.compile``
        needs); UsageError for a model that has none."""
        if fixed_shapes:
            raise UsageError(f"{type(self).__name__} has no compiled inference path (spatial "
                             f"slots have)")
        return None

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def encode(self, images: torch.Tensor, actions: torch.Tensor | None = None,
               num_slots: int | None = None, iterations: int | None = None,
               generator: torch.Generator | None = None, path=None) -> dict[str, torch.Tensor]:
        """uint8 videos [B, T, H, W, 3] (+ actions [B, T-1, A]) -> :meth:`filter`'s outputs.

        The inputs are moved to the model's device, and so are the outputs. ``path``: the
        inference arithmetic (:meth:`inference_path`); None: the training arithmetic.
        """
        images = images.to(self.device)
        actions = None if actions is None else actions.to(self.device)
        b, t = images.shape[:2]
        obs = self.observe(self.prepare(images).flatten(0, 1), path=path)
        fg = obs["fg"].unflatten(0, (b, t)) if "fg" in obs else None
        return self.filter(obs["inputs"].unflatten(0, (b, t)), actions, num_slots, iterations,
                           generator, fg, path)

    # ---- the filter (Eq. 1) --------------------------------------------------------------
    def filter(self, inputs: torch.Tensor, actions: torch.Tensor | None = None,
               num_slots: int | None = None, iterations: int | None = None,
               generator: torch.Generator | None = None, fg: torch.Tensor | None = None,
               path=None) -> dict[str, torch.Tensor]:
        """Run Eq. 1 over inputs [B, T, N, E] with actions [B, T-1, A] (None iff T == 1).

        ``fg`` [B, T, N] is :meth:`observe`'s foreground, where the model has one (spatial
        slots start from it). Returns {"slots" [B, T, K, D], "attn" [B, T, K, N],
        "priors" [B, T-1, K, D], ...}; K is ``num_slots`` or the training K.
        """
        b, t = inputs.shape[:2]
        if t > 1 and (actions is None or actions.shape[:2] != (b, t - 1)):
            raise UsageError(f"a {t}-frame video needs actions [B, {t - 1}, A], got "
                             f"{None if actions is None else tuple(actions.shape)}")
        k = self.cfg.slots.num_slots if num_slots is None else int(num_slots)
        return self.run_filter(inputs, actions, k, iterations, generator, fg, path)

    def run_filter(self, inputs: torch.Tensor, actions: torch.Tensor | None, num_slots: int,
                   iterations: int | None, generator: torch.Generator | None,
                   fg: torch.Tensor | None, path=None) -> dict[str, torch.Tensor]:
        """:meth:`filter` after its checks, with K = ``num_slots`` slots."""
        raise NotImplementedError

    # ---- training ------------------------------------------------------------------------
    def forward(self, images: torch.Tensor, actions: torch.Tensor, step: int, *,
                weights: LossWeights = LossWeights(),
                independent: bool = False) -> dict[str, torch.Tensor]:
        """Same as :meth:`losses` (``forward`` is what DistributedDataParallel wraps)."""
        return self.losses(images, actions, step, weights=weights, independent=independent)

    def losses(self, images: torch.Tensor, actions: torch.Tensor, step: int, *,
               weights: LossWeights = LossWeights(),
               independent: bool = False) -> dict[str, torch.Tensor]:
        """images uint8 [B, T, H, W, 3], actions [B, T-1, A] -> named scalar losses with "total".

        With ``independent`` every frame starts from fresh slots (no dynamics): the warm-up
        phase in which slot attention learns to segment before it learns to track.
        """
        raise NotImplementedError

    def param_groups(self, lr: float, dvae_lr: float | None = None) -> list[dict]:
        """Adam groups: SLATE's dVAE at its own lr (``dvae_lr``, default its config's) without
        warmup (Table 5), the rest at ``lr``."""
        dvae = [p for n, p in self.named_parameters() if n.startswith("dvae.")]
        rest = [p for n, p in self.named_parameters() if not n.startswith("dvae.")]
        groups = [{"params": rest, "lr": lr, "name": "main", "warmup": True}]
        if dvae:
            dvae_lr = self.cfg.dvae.lr if dvae_lr is None else dvae_lr
            groups.append({"params": dvae, "lr": dvae_lr, "name": "dvae", "warmup": False})
        return groups

    @staticmethod
    def stack(slots: list[torch.Tensor], attns: list[torch.Tensor], priors: list[torch.Tensor],
              **more: list[torch.Tensor]) -> dict[str, torch.Tensor]:
        """Per-frame lists (each [B, ...]) -> {"slots", "attn", "priors", **more} over time."""
        empty = slots[0].new_zeros(slots[0].shape[0], 0, *slots[0].shape[1:])
        out = {"slots": torch.stack(slots, 1), "attn": torch.stack(attns, 1)}
        out.update({k: torch.stack(v, 1) for k, v in more.items()})
        out["priors"] = torch.stack(priors, 1) if priors else empty
        return out
