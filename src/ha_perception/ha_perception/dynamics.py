"""Transformer dynamics of dSLATE: ŝ_{t+1} = TD(queries = s_t, keys/values = [s_t, a_t]) (Eq. 1).

Shapes:
    B   batch
    K   slots
    Dz  identity width, Ds state width, D = Dz + Ds
    A   action width (6: w and Δw, the env contract)
    E   dynamics width (Table 5 "transformer dynamics" Hidden Dim.)

Only the state half is predicted; the identity half is copied, ẑ_{t+1} = z_t, which is how dSLATE
enforces factorisation (§2.1). The model has no positional encoding over slots, so it is
permutation-equivariant in K (symmetry). The output layer starts at zero, so an untrained model
predicts "nothing moves", the right prior for sparse transitions.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

__all__ = ["Dynamics", "DynamicsConfig"]


@dataclass(frozen=True)
class DynamicsConfig:
    """Table 5, "transformer dynamics"."""

    layers: int = 4
    heads: int = 4
    hidden: int = 96  #: E
    action_dim: int = 6
    dropout: float = 0.0


class _CrossBlock(nn.Module):
    """Pre-LN cross-attention of the slot queries to [states, action], then an FFN of width 4E."""

    def __init__(self, width: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.norm_q, self.norm_kv, self.norm_ffn = nn.LayerNorm(width), nn.LayerNorm(width), nn.LayerNorm(width)
        self.attn = nn.MultiheadAttention(width, heads, dropout=dropout, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(width, 4 * width), nn.GELU(), nn.Linear(4 * width, width))

    def forward(self, x: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        kv = self.norm_kv(memory)
        x = x + self.attn(self.norm_q(x), kv, kv, need_weights=False)[0]
        return x + self.ffn(self.norm_ffn(x))


class Dynamics(nn.Module):
    """h_t [B, K, D], a_t [B, A] -> ĥ_{t+1} = [z_t, ŝ_{t+1}] [B, K, D]."""

    def __init__(self, cfg: DynamicsConfig, z_dim: int, s_dim: int) -> None:
        super().__init__()
        self.cfg, self.z_dim, self.s_dim = cfg, z_dim, s_dim
        e = cfg.hidden
        # Actions are in metres; normalising them is a property of the data, set by the trainer
        # (and saved with the weights) so that inference sees the same scale.
        self.register_buffer("action_mean", torch.zeros(cfg.action_dim))
        self.register_buffer("action_std", torch.ones(cfg.action_dim))
        self.action_mlp = nn.Sequential(nn.Linear(cfg.action_dim, e), nn.ReLU(), nn.Linear(e, e))
        self.state_in = nn.Linear(s_dim, e)
        self.memory_in = nn.Linear(s_dim, e)
        self.blocks = nn.ModuleList(_CrossBlock(e, cfg.heads, cfg.dropout) for _ in range(cfg.layers))
        self.norm = nn.LayerNorm(e)
        self.out = nn.Linear(e, s_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def set_action_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Per-dimension action mean/std [A] from the training data."""
        self.action_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.action_std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-6))

    def predict_state(self, s: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """ŝ_{t+1} [B, K, Ds] from s_t [B, K, Ds] and a_t [B, A]."""
        a = (action - self.action_mean) / self.action_std
        action_token = self.action_mlp(a).unsqueeze(1)  # [B, 1, E]
        memory = torch.cat([self.memory_in(s), action_token], dim=1)  # [B, K + 1, E]
        x = self.state_in(s)
        for block in self.blocks:
            x = block(x, memory)
        return s + self.out(self.norm(x))  # residual: most entities do not move

    def forward(self, h: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """ĥ_{t+1} = [z_t (copied), ŝ_{t+1}]: [B, K, D]."""
        z, s = h.split([self.z_dim, self.s_dim], dim=-1)
        return torch.cat([z, self.predict_state(s, action)], dim=-1)
