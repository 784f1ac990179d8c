"""The ``infer`` and ``fixed`` paths of :meth:`.attention.SpatialSlotAttention.refine`: the
training loop's arithmetic regrouped into fewer, larger kernels, without autograd (what control
pays per image).

On a CPU an encode is bound by the number of kernels it launches more than by their arithmetic (a
64x64 image gives B x K x N = 16k attention weights per iteration), so the loop here launches
about half as many (``benchmarks/bench_encode.py`` times both; ``benchmarks/results/encode-*.md``):

* the appearance term q.k and the Gaussian log-prior are one batched product of per-slot rows
  ``[q W_k, c]`` with per-token columns ``[x, x^2, y^2, x, y, 1]`` (the prior's quadratic
  expanded, as in ``SpatialSlotAttention.logits``; the background slot's row holds its learned
  logit), where x are the normalised tokens: with W_q and the appearance weight folded into one
  [Din, D] matrix per call, neither q's projection onto k nor k itself is formed;
* the values are not formed either: the weighted mean of v = W_v x is W_v times the weighted
  mean of x, a [K, Din] product per iteration instead of an [N, Din] one per call;
* the foreground weights of the update, the token columns and the background slot's row are
  built once per call, not once per iteration.

The GRU update, the residual MLP and :meth:`~.attention.SpatialSlotAttention.locate` are the
training loop's own. The result equals the training loop's up to float rounding and the bounded
eps term of :func:`_relative_mean` (``tests/ha_perception/test_spatial_infer.py`` checks it on the
shipped checkpoints).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from .seeds import empty_slots

__all__ = ["REST_TOLERANCE", "refine_fast"]

#: the largest weight a non-empty object slot may put outside the foreground before its relative
#: values are read on every token (:func:`_relative_mean`)
REST_TOLERANCE = 1e-3


@torch.no_grad()
def refine_fast(sa, inputs: torch.Tensor, fg: torch.Tensor, u: torch.Tensor, p: torch.Tensor,
                sigma: torch.Tensor, iterations: int,
                every_token: bool = False) -> tuple[torch.Tensor, ...]:
    """``sa.refine`` on its ``infer`` path (``fixed`` with ``every_token``), for a
    :class:`.attention.SpatialSlotAttention` ``sa``: (u, p, sigma, attn [B, K, N]) after
    ``iterations`` refinements of (u, p, sigma) against inputs [B, N, Din] with foreground fg
    [B, N].

    ``every_token``: read every token's relative values, not the foreground subset. The subset
    has a data-dependent size and a per-iteration branch, which break a compiled graph; the full
    sum is exact, has one fixed shape, and the compiler fuses it without forming the
    [B, K, N, H] hidden units.
    """
    core = sa.core
    x = core.norm_inputs(inputs.float())
    b, n, _ = x.shape
    num_slots, d = u.shape[1:]
    u, p, sigma, fg = u.float(), p.float(), sigma.float(), fg.float()
    # cfg.infer_appearance = 0 (eval mode): the Gaussian prior alone decides the attention, so
    # no query is computed
    appearance = sa.training or sa.cfg.infer_appearance != 0
    # q.k = (W_q n(u)) . (W_k x) = n(u) . (W_q^T W_k x): one [Din, D] matrix per call turns a
    # slot's query into a row against the normalised tokens x themselves, so k is never formed
    query = ((core.to_k.weight.t() @ core.to_q.weight) * (sa.appearance * d ** -0.5)
             if appearance else None)
    # per-token columns [x, x^2, y^2, x, y, 1] (x only with appearance): [B, Din + 5, N]
    weight = -0.5 * sa.log_spatial.exp()
    prior_columns = torch.cat([sa.coords_sq.expand(b, -1, -1), x.new_ones(b, n, 1)], -1)
    columns = (torch.cat([x, prior_columns], -1) if appearance else prior_columns
               ).transpose(1, 2)
    # object slots read the foreground they attend to, the background slot what it attends to
    read = torch.cat([fg[:, None].expand(-1, num_slots - 1, -1), fg.new_ones(b, 1, n)], 1)
    # the background slot's row: its learned logit on the column of ones
    background_row = torch.cat([x.new_zeros(4), sa.background_logit.reshape(1).float()])
    background_row = background_row.expand(b, 1, 5)
    eps = x.new_tensor(core.cfg.eps)
    tokens = _tokens(fg) if sa.rel is not None and not every_token else None
    # the background slot's relative hidden units, read with the foreground subset: its
    # position and spread never change
    background_hidden = (_hidden(sa, sa.coords, p[:, -1:], sigma[:, -1:]) if tokens is not None
                         else None)
    # the object slots' positions and spreads (the background slot's are never changed)
    po, so = p[:, :-1], sigma[:, :-1]
    attn = None
    for _ in range(int(iterations)):
        inv = so.reciprocal().square()
        prior = torch.cat([inv, -2.0 * po * inv, (po * po * inv).sum(-1, keepdim=True)], -1)
        rows = torch.cat([prior * weight, background_row], 1)
        if appearance:
            rows = torch.cat([F.linear(core.norm_slots(u), query), rows], -1)
        attn = torch.bmm(rows, columns).softmax(dim=1)  # competition over slots
        w = torch.addcmul(eps, attn, read)
        w = w / w.sum(-1, keepdim=True)  # a weighted mean over tokens
        # the mean of the values v = W_v x is W_v times the mean of x: v is never formed either
        updates = F.linear(torch.bmm(w, x), core.to_v.weight)
        if sa.rel is not None:
            updates = updates + sa.rel[2](_relative_mean(
                sa, w, torch.cat([po, p[:, -1:]], 1), torch.cat([so, sigma[:, -1:]], 1), tokens,
                background_hidden))
        u = core.update(u, updates)
        po, so = sa.locate(attn, fg, po, so)
    p, sigma = torch.cat([po, p[:, -1:]], 1), torch.cat([so, sigma[:, -1:]], 1)
    return u, p, sigma, attn


def _tokens(fg: torch.Tensor) -> torch.Tensor | None:
    """The tokens whose relative values the object slots read: those in any image's foreground,
    then one outside all of them (None: every token is in some image's foreground)."""
    inside = fg.amax(0) > 0
    outside = torch.nonzero(~inside).flatten()
    if len(outside) == 0:
        return None
    return torch.cat([torch.nonzero(inside).flatten(), outside[:1]])


def _hidden(sa, coords: torch.Tensor, pos: torch.Tensor, spread: torch.Tensor) -> torch.Tensor:
    """The relative-position MLP's hidden units of tokens at coords [T, 2] for slots at pos,
    spread [B, K, 2]: [B, K, T, H]."""
    rel = ((coords - pos[:, :, None]) / spread[:, :, None]).clamp_(-sa.rel_range, sa.rel_range)
    return F.linear(rel, sa.rel[0].weight, sa.rel[0].bias).relu_()


def _relative_mean(sa, w: torch.Tensor, p: torch.Tensor, sigma: torch.Tensor,
                   tokens: torch.Tensor | None,
                   background: torch.Tensor | None = None) -> torch.Tensor:
    """The w-weighted mean over tokens of the relative-position MLP's hidden units, [B, K, H]
    (``SpatialSlotAttention._step``), for weights w [B, K, N]; ``background``: the background
    slot's hidden units [B, 1, N, H] if known (its position never changes, so
    :func:`refine_fast` computes them once per call).

    An object slot's weight on a token outside every image's foreground is eps / (its summed
    weight), the same on all of them, so their hidden units enter as one such token's times
    their total weight: exact for an empty slot (its relative coordinates are clamped on every
    token); any other slot puts at most ``REST_TOLERANCE`` of its weight there (else every token
    is read, as it is by the background slot), so it is off by less than that share of a hidden
    unit's range."""
    b, num_slots, n = w.shape

    def mean(weights, h):
        k = weights.shape[1]
        return torch.bmm(weights.reshape(b * k, 1, -1), h.reshape(b * k, h.shape[2], -1)
                         ).reshape(b, k, -1)

    if tokens is None:
        return mean(w, _hidden(sa, sa.coords, p, sigma))
    inner = w[:, :-1, tokens[:-1]]
    rest = (1.0 - inner.sum(-1, keepdim=True)).clamp_min(0.0)
    if bool(((rest[..., 0] > REST_TOLERANCE) & ~empty_slots(sigma[:, :-1])).any()):
        return mean(w, _hidden(sa, sa.coords, p, sigma))  # a slot off the foreground: every token
    h = _hidden(sa, sa.coords[tokens], p[:, :-1], sigma[:, :-1])
    objects = mean(torch.cat([inner, rest], -1), h)  # h: [B, K-1, T, H]
    if background is None:
        background = _hidden(sa, sa.coords, p[:, -1:], sigma[:, -1:])
    return torch.cat([objects, mean(w[:, -1:], background)], 1)
