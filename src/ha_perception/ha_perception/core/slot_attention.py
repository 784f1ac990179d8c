"""Slot attention over token embeddings, with learned Gaussian initial slots (SLATE, paper App.
B.1).

Shapes:
    B   batch
    N   tokens (the flattened token grid)
    Din input (token embedding) width
    K   slots
    D   slot width (D = Dz + Ds, the entity h^k = (z^k, s^k), Table 5)

Slot attention runs in fp32 even under autocast: its softmax over slots followed by the
renormalisation over inputs overflows in half precision (a known SLATE failure mode).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn

from ha_msgs_py.errors import UsageError

__all__ = ["SlotAttention", "SlotAttentionConfig"]


@dataclass(frozen=True)
class SlotAttentionConfig:
    """Slot attention hyperparameters (Table 5, "Slot attention")."""

    num_slots: int = 5  #: K during training (objects + 1)
    iterations: int = 3  #: refinement steps during training (7 when building the buffer)
    slot_dim: int = 192  #: D = width of h^k
    z_dim: int = 96  #: Dz, the identity half; the state half is Ds = D - Dz
    mlp_hidden: int = 192  #: width of the residual MLP after the GRU
    eps: float = 1e-8  #: added to attention before renormalising over inputs
    implicit: bool = False  #: backpropagate through the last iteration only (see SlotAttention)

    @property
    def s_dim(self) -> int:
        return self.slot_dim - self.z_dim

    def __post_init__(self) -> None:
        if not 0 < self.z_dim < self.slot_dim:
            raise UsageError(f"z_dim must be in (0, slot_dim), got {self.z_dim} of "
                             f"{self.slot_dim}")
        if self.num_slots < 1 or self.iterations < 1:
            raise UsageError("num_slots and iterations must be >= 1")


class SlotAttention(nn.Module):
    """Iterative competitive attention of K slots over N inputs (Locatello et al., used by SLATE).

    The initial guess ĥ_0 is drawn i.i.d. from N(μ, σ²) with μ, log σ learned and shared by all
    slots (App. B.1), so any K works at inference. Later frames pass their own initial slots
    (ĥ_{t+1} = [z_t, ŝ_{t+1}], Eq. 1).

    With ``implicit`` the iterations before the last run without gradient: slot attention is
    treated as a fixed-point map and differentiated implicitly to first order (Chang et al.,
    "Object Representations as Fixed Points", 2022), which conditions training better than
    backpropagating through the unrolled iterations. The initial slots then receive gradient
    only through the consistency term and the last iteration's input.

    SLATE refines its slots with :meth:`forward`;
    :class:`ha_perception.spatial.attention.SpatialSlotAttention` is built around this module
    and uses its layers, :meth:`keys_values`, :meth:`iterate` and :meth:`update` with a step of
    its own.
    """

    def __init__(self, cfg: SlotAttentionConfig, input_dim: int, width: int | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        #: D, the width of the slot vector: ``cfg.slot_dim``, unless a variant keeps part of the
        #: entity outside it (spatial slots: the vector is z, the state s is the slot's position)
        self.width = d = cfg.slot_dim if width is None else int(width)
        self.mu = nn.Parameter(torch.zeros(1, 1, d))
        self.log_sigma = nn.Parameter(torch.zeros(1, 1, d))
        nn.init.xavier_uniform_(self.mu)
        nn.init.xavier_uniform_(self.log_sigma)
        self.norm_inputs = nn.LayerNorm(input_dim)
        self.norm_slots = nn.LayerNorm(d)
        self.norm_mlp = nn.LayerNorm(d)
        self.to_q = nn.Linear(d, d, bias=False)
        self.to_k = nn.Linear(input_dim, d, bias=False)
        self.to_v = nn.Linear(input_dim, d, bias=False)
        self.gru = nn.GRUCell(d, d)
        self.mlp = nn.Sequential(nn.Linear(d, cfg.mlp_hidden), nn.ReLU(),
                                 nn.Linear(cfg.mlp_hidden, d))

    def initial_slots(self, batch: int, num_slots: int,
                      generator: torch.Generator | None = None) -> torch.Tensor:
        """ĥ_0 ~ N(μ, σ²) i.i.d. per slot: [B, K, D]."""
        # drawn where the generator lives (the CPU by default), so a seed gives the same slots on
        # any device
        noise = torch.randn(batch, num_slots, self.width, generator=generator,
                            device=generator.device if generator is not None else self.mu.device,
                            dtype=self.mu.dtype)
        return self.mu + self.log_sigma.exp() * noise.to(self.mu.device)

    def forward(self, inputs: torch.Tensor, slots: torch.Tensor,
                iterations: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Refine ``slots`` [B, K, D] against ``inputs`` [B, N, Din].

        Returns (slots [B, K, D], attn [B, K, N]); attn is the last iteration's softmax over slots,
        so each token's mass summed over slots is 1.
        """
        iterations = self.cfg.iterations if iterations is None else int(iterations)
        with torch.autocast(device_type=inputs.device.type, enabled=False):
            k, v = self.keys_values(inputs.float())
            (slots,), attn = self.iterate(lambda s: self._step(s, k, v), (slots.float(),),
                                          iterations)
        return slots, attn

    def keys_values(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The keys (scaled by D^-1/2) and values [B, N, D] of inputs [B, N, Din]."""
        x = self.norm_inputs(inputs)
        return self.to_k(x) * (self.width ** -0.5), self.to_v(x)

    def iterate(self, step: Callable[..., tuple], state: tuple[torch.Tensor, ...],
                iterations: int) -> tuple[tuple[torch.Tensor, ...], torch.Tensor | None]:
        """``iterations`` refinement steps of a slot state (a tuple of tensors; ``step(*state)``
        returns the next state and its attention) -> (the state, the last step's attention).

        With ``cfg.implicit`` the last step starts from the detached state (see the class doc).
        """
        attn = None
        for i in range(iterations):
            if self.cfg.implicit and i == iterations - 1 and iterations > 1:
                state = tuple(t.detach() for t in state)
            *state, attn = step(*state)
        return tuple(state), attn

    def update(self, slots: torch.Tensor, updates: torch.Tensor) -> torch.Tensor:
        """The GRU and the residual MLP: slots [B, K, D] after their updates [B, K, D]."""
        b, num_slots, d = slots.shape
        slots = self.gru(updates.reshape(-1, d), slots.reshape(-1, d)).reshape(b, num_slots, d)
        return slots + self.mlp(self.norm_mlp(slots))

    def _step(self, slots: torch.Tensor, k: torch.Tensor,
              v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q = self.to_q(self.norm_slots(slots))  # [B, K, D]
        logits = torch.einsum("bnd,bkd->bkn", k, q)  # [B, K, N]
        attn = logits.softmax(dim=1)  # competition: softmax over slots
        weights = attn + self.cfg.eps
        weights = weights / weights.sum(dim=-1, keepdim=True)  # weighted mean over inputs
        updates = torch.einsum("bkn,bnd->bkd", weights, v)
        return self.update(slots, updates), attn
