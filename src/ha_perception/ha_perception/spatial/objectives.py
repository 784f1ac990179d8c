"""Training signals of the spatial slots (:mod:`.attention`): slots of consecutive frames paired by
attention overlap, the dynamics' track term, and the identity InfoNCE on z."""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["pair_slots", "track_loss", "identity_nce"]


@torch.no_grad()
def pair_slots(attn_t: torch.Tensor, attn_next: torch.Tensor, valid_t: torch.Tensor | None = None,
               valid_next: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Which slot of the next frame is slot k of this one: attn_t, attn_next [..., K, N] -> [...,
    K].

    Hungarian matching on attention overlap. Between two frames of the dataset exactly one object
    moved, so the overlap pairs every other object with itself, and the one pair left over is the
    moved object before and after: the free signal the track and identity terms learn from.
    Slots outside ``valid_t`` / ``valid_next`` [..., K] (empty slots) are matched last, and the
    second result says which pairs join two valid slots.
    """
    from scipy.optimize import linear_sum_assignment

    lead, k = attn_t.shape[:-2], attn_t.shape[-2]
    vt = torch.ones(attn_t.shape[:-1], dtype=torch.bool,
                    device=attn_t.device) if valid_t is None else valid_t
    vn = torch.ones(attn_next.shape[:-1], dtype=torch.bool,
                    device=attn_t.device) if valid_next is None else valid_next
    overlap = torch.einsum("...kn,...jn->...kj", attn_t, attn_next).float()
    overlap = torch.where(vt[..., :, None] & vn[..., None, :], overlap,
                          torch.full_like(overlap, -1e6))
    overlap = overlap.cpu().numpy().reshape(-1, k, k)
    match = np.stack([linear_sum_assignment(-o)[1]
                      for o in overlap]) if len(overlap) else np.zeros((0, k), int)
    match = torch.as_tensor(match.reshape(*lead, k), device=attn_t.device)
    return match, vt & torch.gather(vn, -1, match)


def _masked_mean(x: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Mean of x over the ``valid`` entries (all where None; 0 when none is valid)."""
    if valid is None:
        return x.mean()
    v = valid.to(x)
    return (x * v).sum() / v.sum().clamp_min(1)


def track_loss(prior_s: torch.Tensor, next_s: torch.Tensor, match: torch.Tensor,
               valid: torch.Tensor | None = None) -> torch.Tensor:
    """Squared error of predicted states prior_s [..., K, Ds] against the paired slots' next_s
    [..., K, Ds] (mean over the ``valid`` pairs)."""
    target = torch.gather(next_s, -2, match[..., None].expand(*match.shape, next_s.shape[-1]))
    return _masked_mean(((prior_s - target.detach()) ** 2).sum(-1), valid)


def identity_nce(z_t: torch.Tensor, z_next: torch.Tensor, match: torch.Tensor, temperature: float,
                 valid: torch.Tensor | None = None,
                 valid_next: torch.Tensor | None = None) -> torch.Tensor:
    """InfoNCE: slot k's z [..., K, Dz] must be nearest (Euclidean, Alg. 2's align cost) to its
    paired slot's z in the next frame among that frame's K slots; mean cross-entropy over the
    ``valid`` pairs, with the next frame's empty slots (outside ``valid_next``) no candidates."""
    k = z_t.shape[-2]
    d = torch.cdist(z_t.reshape(-1, k, z_t.shape[-1]),
                    z_next.reshape(-1, k, z_next.shape[-1])) ** 2
    logits = -d / temperature
    if valid_next is not None:
        logits = logits.masked_fill(~valid_next.reshape(-1, 1, k), -1e9)
    ce = F.cross_entropy(logits.reshape(-1, k), match.reshape(-1), reduction="none")
    return _masked_mean(ce, None if valid is None else valid.reshape(-1))
