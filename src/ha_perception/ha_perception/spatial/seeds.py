"""Where the spatial slots start (the ``cpu`` filter's object prior, :mod:`.attention`): the median
background, the foreground it marks, and one seed per foreground blob (empty seeds off the
image)."""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ha_msgs_py.errors import UsageError

__all__ = ["EMPTY_POSITION", "EMPTY_SIGMA", "MIN_SEED_TOKENS", "empty_slots",
           "estimate_background", "foreground", "measure_object_mass", "seed_slots",
           "snap_to_seeds"]

MIN_SEED_TOKENS = 1.0  #: a blob is never split into parts of fewer foreground tokens than this

#: where a seed without an object goes: off the image, so that its Gaussian prior reaches no token
EMPTY_POSITION = -1.0
EMPTY_SIGMA = 1e-6


@torch.no_grad()
def seed_slots(fg: torch.Tensor, coords: torch.Tensor, num_objects: int, steps: int,
               sigma_min: float, sigma_max: float,
               min_mass: float = 0.0, small_mass: float = 0.0,
               fill: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Object seeds from the foreground: (p [M, k, 2], sigma [M, k, 2]) for fg [M, N], coords [N,
    2].

    Per image: the connected components of the foreground tokens (fg > 1/2) are the candidate
    objects. Each gets one seed; seeds left over go, one at a time, to the component with the
    most foreground per seed (a stack of three blocks gets three) while every seed of it keeps
    at least ``min_mass`` tokens, and ``steps`` Lloyd steps of a foreground-weighted k-means
    inside a component place its seeds (initialised at quantiles along its principal axis, so a
    stack is cut across). With more components than seeds the heaviest are kept. Seeds left
    over after that (an image with fewer objects than seeds, such as a partial goal) are empty
    slots: off the image with a vanishing spread, so that they attend to nothing.

    With ``small_mass`` > 0, seeds still empty then go to the objects too small for a blob: the
    connected components of partly foreground tokens (fg > 0) that hold no blob token, heaviest
    first, each with at least ``small_mass`` tokens of foreground (a token of 2 x 2 pixels with
    one foreground pixel holds 0.25).

    With ``fill``, seeds still empty after that go to the blobs as the spare seeds above did but
    without ``min_mass`` (at most a seed per token): where the caller knows how many objects the
    image shows (control's K = objects + 1), a blob left with fewer seeds than objects is two
    touching objects, such as a small one beside a large one that no part-blob rule cuts.
    """
    from scipy import ndimage

    m, n = fg.shape
    k = int(num_objects)
    g = int(round(n ** 0.5))
    w_all = fg.detach().float().cpu().numpy()
    xy = coords.cpu().numpy()
    # per-token columns of the weighted moments (1, x, y, x^2, y^2) that a blob's seed reads
    columns = np.concatenate([np.ones((n, 1)), xy, xy ** 2], 1).T
    connectivity = np.ones((3, 3))  # diagonal neighbours join a blob
    p = np.full((m, k, 2), EMPTY_POSITION, np.float32)
    sigma = np.full((m, k, 2), EMPTY_SIGMA, np.float32)
    for i in range(m):
        w = w_all[i]
        labels, count = ndimage.label((w > 0.5).reshape(g, g), structure=connectivity)
        if count == 0 or k == 0:
            continue
        labels = labels.ravel()
        # every blob's moments in one pass over the tokens: [count, 5]
        moments = np.stack([np.bincount(labels, w * c, count + 1)[1:] for c in columns], 1)
        mass = moments[:, 0]
        keep = np.argsort(-mass, kind="stable")[:k]
        size = np.bincount(labels, minlength=count + 1)[1:][keep]
        mass, moments = mass[keep], moments[keep]
        seeds = _spare_seeds(np.ones(len(keep), dtype=int), mass, size, k - len(keep),
                             max(min_mass, MIN_SEED_TOKENS))
        small = (np.zeros((0, 2)), np.zeros((0, 2)))
        if small_mass > 0 and seeds.sum() < k:
            small = _small_components(w.reshape(g, g), labels.reshape(g, g) > 0, xy, small_mass,
                                      k - int(seeds.sum()))
        if fill:
            seeds = _spare_seeds(seeds, mass, size, k - int(seeds.sum()) - len(small[0]),
                                 MIN_SEED_TOKENS)
        # a blob with one seed: its weighted mean and spread; one with more: k-means (_split)
        mean = moments[:, 1:3] / mass[:, None]
        spread = np.sqrt(np.clip(moments[:, 3:5] / mass[:, None] - mean ** 2, 0.0, None))
        slot = 0
        for j, count_c in enumerate(seeds):
            if count_c == 1:
                cp, cs = mean[j:j + 1], spread[j:j + 1]
            else:
                tokens = np.flatnonzero(labels == keep[j] + 1)
                cp, cs = _split(xy[tokens], w[tokens], int(count_c), steps)
            p[i, slot:slot + count_c], sigma[i, slot:slot
                                             + count_c] = cp, np.clip(cs, sigma_min, sigma_max)
            slot += count_c
        cp, cs = small
        p[i, slot:slot + len(cp)], sigma[i, slot:slot + len(cp)] = cp, np.clip(
            cs, sigma_min, sigma_max)
    return torch.from_numpy(p).to(coords), torch.from_numpy(sigma).to(coords)


def _spare_seeds(seeds: np.ndarray, mass: np.ndarray, size: np.ndarray, spare: int,
                 least: float) -> np.ndarray:
    """``seeds`` per blob [B] with up to ``spare`` more, one at a time to the blob of most
    foreground (``mass``) per seed, while each of its seeds keeps ``least`` and it has a token
    (``size``) per seed."""
    seeds = seeds.copy()
    for _ in range(max(spare, 0)):
        best = int(np.argmax(mass / seeds))
        if mass[best] / (seeds[best] + 1) < least or seeds[best] >= size[best]:
            break  # no blob holds another object: the rest stay empty
        seeds[best] += 1
    return seeds


def _small_components(w: np.ndarray, blob: np.ndarray, xy: np.ndarray, small_mass: float,
                      most: int) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean and spread [<= most, 2] of the heaviest components of partly foreground
    tokens (w [G, G] > 0) that hold no ``blob`` token and at least ``small_mass`` foreground."""
    from scipy import ndimage

    labels, count = ndimage.label(w > 0, structure=np.ones((3, 3)))
    if count == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    labels, flat = labels.ravel(), w.ravel()
    mass = np.bincount(labels, flat, count + 1)[1:]
    has_blob = np.bincount(labels, blob.ravel(), count + 1)[1:] > 0
    pick = [j for j in np.argsort(-mass, kind="stable")
            if not has_blob[j] and mass[j] >= small_mass][:most]
    centres, spreads = [], []
    for j in pick:
        tokens = labels == j + 1
        wt, pts = flat[tokens], xy[tokens]
        mean = (wt[:, None] * pts).sum(0) / wt.sum()
        var = (wt[:, None] * (pts - mean) ** 2).sum(0) / wt.sum()
        centres.append(mean)
        spreads.append(np.sqrt(var))
    return np.reshape(centres, (-1, 2)), np.reshape(spreads, (-1, 2))


def _split(xy: np.ndarray, w: np.ndarray, k: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """k >= 2 seeds inside one component: weighted k-means from quantiles along the principal
    axis."""
    mean = (w[:, None] * xy).sum(0) / w.sum()
    centred = xy - mean
    cov = (w[:, None, None] * centred[:, :, None] * centred[:, None, :]).sum(0) / w.sum()
    axis = np.linalg.eigh(cov)[1][:, -1]
    proj = centred @ axis
    order = np.argsort(proj, kind="stable")
    cum = np.cumsum(w[order]) / w.sum()
    centres = np.stack([xy[order[min(np.searchsorted(cum, (j + 0.5) / k), len(order) - 1)]]
                        for j in range(k)])
    previous = None
    for _ in range(steps):
        assign = ((xy[:, None] - centres[None]) ** 2).sum(-1).argmin(1)
        if previous is not None and np.array_equal(assign, previous):
            break  # converged: the same assignment gives the same centres from here on
        total, mean = _cluster_moments(assign, w, xy, k)
        mine = total > 0
        centres[mine] = mean[mine]  # a seed that won no token stays where it was
        previous = assign
    assign = ((xy[:, None] - centres[None]) ** 2).sum(-1).argmin(1)
    total = np.bincount(assign, w, k)
    sq = np.stack([np.bincount(assign, w * (xy[:, c] - centres[assign, c]) ** 2, k)
                   for c in range(2)], 1)
    spread = np.sqrt(sq / np.where(total > 0, total, 1.0)[:, None])
    return centres, spread


def _cluster_moments(assign: np.ndarray, w: np.ndarray, xy: np.ndarray,
                     k: int) -> tuple[np.ndarray, np.ndarray]:
    """Each of k clusters' summed weight [k] and weighted mean position [k, 2] (0 where it holds
    no token) for tokens assigned to clusters ``assign`` [n]."""
    total = np.bincount(assign, w, k)
    sums = np.stack([np.bincount(assign, w * xy[:, c], k) for c in range(2)], 1)
    return total, sums / np.where(total > 0, total, 1.0)[:, None]


@torch.no_grad()
def snap_to_seeds(p: torch.Tensor, sigma: torch.Tensor, movable: torch.Tensor,
                  seed_p: torch.Tensor, seed_sigma: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """(p, sigma) [B, K, 2] with each ``movable`` [B, K] slot moved onto one seed of
    (seed_p, seed_sigma) [B, S, 2] (:func:`seed_slots`; its empty seeds are skipped): the
    assignment of least summed distance, so that no two slots take one seed. Slots left over
    (more movable slots than seeds) keep their own."""
    from scipy.optimize import linear_sum_assignment

    p, sigma = p.clone(), sigma.clone()
    real = ~empty_slots(seed_sigma)
    for b in range(p.shape[0]):
        rows, cols = torch.nonzero(movable[b]).flatten(), torch.nonzero(real[b]).flatten()
        if len(rows) == 0 or len(cols) == 0:
            continue
        cost = torch.cdist(p[b, rows].double(), seed_p[b, cols].double()).cpu().numpy()
        r, c = linear_sum_assignment(cost)
        p[b, rows[r]], sigma[b, rows[r]] = seed_p[b, cols[c]], seed_sigma[b, cols[c]]
    return p, sigma


def empty_slots(sigma: torch.Tensor) -> torch.Tensor:
    """Which slots are empty (seeded without an object): sigma [..., K, 2] -> [..., K] bool."""
    return sigma[..., 0] < 10 * EMPTY_SIGMA


def estimate_background(frames: torch.Tensor) -> torch.Tensor:
    """Per-pixel median of frames [F, C, S, S] -> [C, S, S] (the empty scene).

    Each pixel shows the background in most frames (objects cover a few percent of the image and
    move between episodes), so the median recovers the empty scene without rendering it.
    """
    if frames.ndim != 4 or len(frames) == 0:
        raise UsageError(f"background estimation needs frames [F, C, S, S], got "
                         f"{tuple(frames.shape)}")
    return frames.median(dim=0).values


def foreground(x: torch.Tensor, background: torch.Tensor, threshold: float,
               patch: int) -> torch.Tensor:
    """Share of foreground pixels per token: x [M, 3, S, S], background [3, S, S] -> [M, N] in [0,
    1]."""
    diff = (x - background).abs().sum(1, keepdim=True)  # [M, 1, S, S]
    fg = (diff > threshold).float()
    if patch > 1:
        fg = F.avg_pool2d(fg, patch)
    return fg.flatten(1)


def measure_object_mass(x: torch.Tensor, background: torch.Tensor, threshold: float, patch: int,
                        num_objects: int) -> float:
    """Foreground tokens per object over frames x [F, 3, S, S] that all show ``num_objects``
    objects."""
    return (float(foreground(x, background, threshold, patch).sum(-1).mean())
            / max(int(num_objects), 1))
