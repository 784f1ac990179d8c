"""SLATE's autoregressive transformer decoder over dVAE tokens (paper App. B.1, Table 5).

Shapes:
    B   batch
    N   tokens (the flattened token grid, raster order)
    V   vocabulary size (index V is BOS)
    K   slots
    D   slot width
    E   transformer width (Table 5 "Hidden Dim.")

The decoder reconstructs the token sequence with the slots as keys/values: input BOS + tokens[:-1],
target tokens, causal self-attention, then cross-attention to the projected slots. Its token
cross-entropy is the only signal that trains slot attention in the ``paper`` configuration.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..core.dynamics import feed_forward

__all__ = ["TokenEmbedding", "TransformerDecoder", "TransformerDecoderConfig"]


@dataclass(frozen=True)
class TransformerDecoderConfig:
    """Table 5, "transformer decoder"."""

    layers: int = 4
    heads: int = 4
    dropout: float = 0.1


class TokenEmbedding(nn.Module):
    """Dictionary over V + 1 ids (the extra one is BOS) plus a learned positional embedding.

    Lookup by index, so no gradient reaches the dVAE through the tokens (SLATE).
    """

    def __init__(self, vocab_size: int, width: int, num_tokens: int, dropout: float) -> None:
        super().__init__()
        self.bos = vocab_size
        self.table = nn.Embedding(vocab_size + 1, width)
        self.pos = nn.Parameter(torch.zeros(1, num_tokens, width))
        nn.init.trunc_normal_(self.pos, std=0.02)
        self.drop = nn.Dropout(dropout)

    def forward(self, ids: torch.Tensor) -> torch.Tensor:
        """ids [B, N] -> embeddings [B, N, E]."""
        return self.drop(self.table(ids) + self.pos[:, : ids.shape[1]])

    def shifted(self, ids: torch.Tensor) -> torch.Tensor:
        """Decoder input BOS + ids[:, :-1], embedded: [B, N, E]."""
        bos = torch.full_like(ids[:, :1], self.bos)
        return self(torch.cat([bos, ids[:, :-1]], dim=1))


class _Block(nn.Module):
    """Pre-LN: causal self-attention, cross-attention to slots, FFN of width 4E."""

    def __init__(self, width: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.norm1, self.norm2, self.norm3 = (nn.LayerNorm(width) for _ in range(3))
        self.self_attn = nn.MultiheadAttention(width, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(width, heads, dropout=dropout, batch_first=True)
        self.ffn = feed_forward(width, dropout)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, causal: torch.Tensor) -> torch.Tensor:
        h = self.norm1(x)
        x = x + self.self_attn(h, h, h, attn_mask=causal, need_weights=False)[0]
        x = x + self.cross_attn(self.norm2(x), memory, memory, need_weights=False)[0]
        return x + self.ffn(self.norm3(x))


class TransformerDecoder(nn.Module):
    """p(tokens | slots), autoregressive (SLATE); ``loss`` is the summed token CE per image."""

    def __init__(self, cfg: TransformerDecoderConfig, embedding: TokenEmbedding, slot_dim: int,
                 vocab_size: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.embedding = embedding  # shared with the slot-attention input (SLATE)
        width = embedding.table.embedding_dim
        self.slot_proj = nn.Linear(slot_dim, width, bias=False)
        self.blocks = nn.ModuleList(_Block(width, cfg.heads, cfg.dropout)
                                    for _ in range(cfg.layers))
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, vocab_size, bias=False)

    def logits(self, ids: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
        """Teacher-forced logits for ids [B, N] given slots [B, K, D]: [B, N, V]."""
        x = self.embedding.shifted(ids)
        n = ids.shape[1]
        causal = torch.triu(torch.ones(n, n, dtype=torch.bool, device=ids.device), diagonal=1)
        memory = self.slot_proj(slots)
        for block in self.blocks:
            x = block(x, memory, causal)
        return self.head(self.norm(x))

    def loss(self, ids: torch.Tensor, slots: torch.Tensor,
             attn: torch.Tensor | None = None) -> torch.Tensor:
        """Token cross-entropy summed over tokens, averaged over images: [] (``attn`` is
        unused)."""
        logits = self.logits(ids, slots)
        ce = F.cross_entropy(logits.flatten(0, 1), ids.flatten(), reduction="sum")
        return ce / ids.shape[0]
