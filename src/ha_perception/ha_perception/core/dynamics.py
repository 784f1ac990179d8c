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
import torch.nn.functional as F
from torch import nn

__all__ = ["Dynamics", "DynamicsConfig", "feed_forward"]


@dataclass(frozen=True)
class DynamicsConfig:
    """Table 5, "transformer dynamics"."""

    layers: int = 4
    heads: int = 4
    hidden: int = 96  #: E
    action_dim: int = 6
    dropout: float = 0.0


def feed_forward(width: int, dropout: float | None = None) -> nn.Sequential:
    """The FFN of width 4E of a pre-LN transformer block, a Dropout last where ``dropout`` is
    given (SLATE's decoder)."""
    layers = [nn.Linear(width, 4 * width), nn.GELU(), nn.Linear(4 * width, width)]
    return nn.Sequential(*layers, *([] if dropout is None else [nn.Dropout(dropout)]))


class _CrossBlock(nn.Module):
    """Pre-LN cross-attention of the slot queries to [states, action], then an FFN of width 4E."""

    def __init__(self, width: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.norm_q, self.norm_kv, self.norm_ffn = (nn.LayerNorm(width) for _ in range(3))
        self.attn = nn.MultiheadAttention(width, heads, dropout=dropout, batch_first=True)
        self.ffn = feed_forward(width)

    def forward(self, x: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        kv = self.norm_kv(memory)
        x = x + self.attn(self.norm_q(x), kv, kv, need_weights=False)[0]
        return x + self.ffn(self.norm_ffn(x))

    def forward_shared(self, x: torch.Tensor, states: torch.Tensor,
                       actions: torch.Tensor) -> torch.Tensor:
        """``forward`` for P candidates whose memory differs only in the action token: queries x
        [K, E] (shared) or [P, K, E], memory = [states [K, E] (shared), actions [P, E]] -> [P, K,
        E].

        The keys and values of the K state tokens (and, for shared x, the queries) are projected
        once, and attention to them is one matrix product per head over all P·K queries, instead of
        P small products. The same arithmetic as ``forward`` up to float rounding.
        """
        attn = self.attn
        heads, width = attn.num_heads, attn.embed_dim
        dh = width // heads
        w_q, w_k, w_v = attn.in_proj_weight.chunk(3)
        b_q, b_k, b_v = attn.in_proj_bias.chunk(3)
        kv_s, kv_a = self.norm_kv(states), self.norm_kv(actions)
        k_s, v_s = F.linear(kv_s, w_k, b_k).view(-1, heads,
                                                 dh), F.linear(kv_s, w_v, b_v).view(-1, heads, dh)
        k_a, v_a = F.linear(kv_a, w_k, b_k).view(-1, heads,
                                                 dh), F.linear(kv_a, w_v, b_v).view(-1, heads, dh)
        # [(P,) K, H, dh]
        q = F.linear(self.norm_q(x), w_q, b_q).unflatten(-1, (heads, dh)) * dh ** -0.5
        p, k = actions.shape[0], states.shape[0]
        if x.dim() == 2:  # every candidate has the same queries
            logit_s = torch.einsum("qhd,khd->hqk", q, k_s).expand(p, heads, k, k)
            logit_a = torch.einsum("qhd,phd->phq", q, k_a)
        else:
            logit_s = torch.einsum("pqhd,khd->phqk", q, k_s)
            logit_a = torch.einsum("pqhd,phd->phq", q, k_a)
        logits = torch.cat([logit_s, logit_a.unsqueeze(-1)], dim=-1)  # [P, H, K, K + 1]
        # softmax written out: torch's kernel is slow on a last dimension this short (K + 1;
        # benchmarks/results/perception-notes.md)
        weights = (logits - logits.amax(dim=-1, keepdim=True)).exp()
        weights = weights / weights.sum(dim=-1, keepdim=True)
        out = torch.einsum("phqk,khd->pqhd", weights[..., :k],
                           v_s) + weights[..., k].transpose(1, 2)[..., None] \
            * v_a[:, None]
        x = x + attn.out_proj(out.flatten(-2))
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
        self.blocks = nn.ModuleList(_CrossBlock(e, cfg.heads, cfg.dropout)
                                    for _ in range(cfg.layers))
        self.norm = nn.LayerNorm(e)
        self.out = nn.Linear(e, s_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def set_action_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Per-dimension action mean/std [A] from the training data."""
        self.action_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.action_std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-6))

    def predict_state(self, s: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """ŝ_{t+1} [B, K, Ds] from s_t [B, K, Ds] and a_t [B, A].

        When s is one state set broadcast over the batch (``s_t.expand(B, K, Ds)``, stride 0 along
        B: a planner scoring B candidate actions from the same state), what the rows share is
        computed once (``_CrossBlock.forward_shared``); the result is the same.
        """
        a = (action - self.action_mean) / self.action_std
        if (s.dim() == 3 and s.shape[0] > 1 and s.stride(0) == 0 and a.shape[0] == s.shape[0]
            and len(self.blocks)
                and not self.training):
            return self._predict_shared(s[0], a)
        action_token = self.action_mlp(a).unsqueeze(1)  # [B, 1, E]
        memory = torch.cat([self.memory_in(s), action_token], dim=1)  # [B, K + 1, E]
        x = self.state_in(s)
        for block in self.blocks:
            x = block(x, memory)
        return s + self.out(self.norm(x))  # residual: most entities do not move

    def _predict_shared(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """ŝ_{t+1} [B, K, Ds] from one state set s [K, Ds] under B normalised actions a [B, A]."""
        actions, states, x = self.action_mlp(a), self.memory_in(s), self.state_in(s)
        for block in self.blocks:
            x = block.forward_shared(x, states, actions)
        return s + self.out(self.norm(x))

    def forward(self, h: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """ĥ_{t+1} = [z_t (copied), ŝ_{t+1}]: [B, K, D]."""
        z, s = h.split([self.z_dim, self.s_dim], dim=-1)
        return torch.cat([z, self.predict_state(s, action)], dim=-1)
