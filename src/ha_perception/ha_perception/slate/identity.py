"""The identity term of the SLATE-style filter (``identity_weight``): Alg. 2's align, trained, for
:meth:`.model.Slate.identity_loss` (spatial slots use
:func:`ha_perception.spatial.objectives.identity_nce`)."""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["identity_loss"]


def identity_loss(slot_attention, z_dim: int, last_inputs: torch.Tensor, first_slots: torch.Tensor,
                  last_attn: torch.Tensor, temperature: float = 0.1) -> torch.Tensor:
    """Alg. 2's align, trained: z from fresh slots on the last frame must name frame 0's objects.

    The filter keeps slot k on one object along the video, so it says which object each
    slot of an independent encoding of the last frame is (Hungarian on attention overlap
    with the filter's last-frame slots). Objects have moved since frame 0, so a softmax over
    -||z_i - z_j^0||² / temperature toward the filter's slot j (InfoNCE over the K slots)
    pushes z to carry what stays the same: the identity that current-to-goal alignment needs.
    The temperature matters: z of distinct objects lie close together, so -d² alone gives
    near-uniform logits and the loss stays at chance (benchmarks/results/perception-notes.md).
    last_inputs [B, N, E], first_slots [B, K, D], last_attn [B, K, N] -> scalar.
    """
    from scipy.optimize import linear_sum_assignment

    b, k = first_slots.shape[:2]
    dz = z_dim
    fresh, attn = slot_attention(last_inputs, slot_attention.initial_slots(b, k).to(last_inputs))
    with torch.no_grad():
        overlap = torch.einsum("bkn,bjn->bkj", attn, last_attn).float().cpu().numpy()
    target = torch.as_tensor(np.stack([linear_sum_assignment(-o)[1] for o in overlap]),
                             # [B, K]: fresh slot i is the filter's slot target[i]
                             device=last_inputs.device)
    with torch.autocast(device_type=last_inputs.device.type, enabled=False):
        d = torch.cdist(fresh[..., :dz].float(), first_slots[..., :dz].float()) ** 2  # [B, K, K]
        return F.cross_entropy(-d.flatten(0, 1) / temperature, target.flatten())
