"""Figures: success vs objects (paper Fig. 4), hyper-parameter sweeps (Fig. 7), and the graph's
t-SNE with each node's mean attention mask (Fig. 3a). Matplotlib is imported lazily (Agg)."""
from __future__ import annotations

import io
import math
import textwrap
from collections import defaultdict
from pathlib import Path

import numpy as np

from ha_msgs_py.errors import UsageError
from ha_msgs_py.files import atomic_write_bytes
from ha_planner.graph import TransitionGraph

from .rows import method_label

__all__ = ["plot_success_vs_objects", "plot_sweep", "plot_graph", "plot_node_masks"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path, curves=()) -> Path:
    """Grid and legend on each of the axes ``curves``; the figure to ``path`` (120 dpi), closed."""
    for ax in curves:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    try:
        save_png(fig, path)
    finally:
        _pyplot().close(fig)
    return Path(path)


def save_png(fig, path: str | Path) -> Path:
    """``fig`` as a 120 dpi PNG, rendered in memory and written atomically (a full disk is one
    OSError naming ``path``, no half-written file)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=120, format="png")
    return atomic_write_bytes(path, buffer.getvalue())


def plot_success_vs_objects(rows: list[dict], path: str | Path) -> Path:
    """Fig. 4: mean fractional success ± standard error vs the number of objects, per method."""
    plt = _pyplot()
    panels = sorted({(r["env"], r["setting"]) for r in rows})
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), squeeze=False)
    for ax, (env, setting) in zip(axes[0], panels):
        curves: dict[str, list[dict]] = defaultdict(list)
        for r in rows:
            if (r["env"], r["setting"]) == (env, setting) and "sweep" not in r:
                curves[method_label(r)].append(r)
        for label, rs in sorted(curves.items()):
            rs = sorted(rs, key=lambda r: r["objects"])
            ax.errorbar([r["objects"] for r in rs], [r["mean"] for r in rs],
                        yerr=[r["se"] for r in rs], marker="o", capsize=3, label=label)
        ax.set(title=f"{env} ({setting})", xlabel="objects", ylabel="fractional success",
               ylim=(-0.02, 1.02))
        ax.set_xticks(sorted({r["objects"] for r in rows}))
    return _save(fig, path, axes[0])


def plot_sweep(rows: list[dict], param: str, path: str | Path) -> Path:
    """Fig. 7: fractional success (mean ± s.e. over seeds) vs a swept value (clusters, buffer,
    slots, any ``ha sweep`` option), one curve per object count, titled with the env and
    method."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 3.4))
    by_n: dict[int, list[dict]] = defaultdict(list)
    for r in rows:
        if r.get("sweep") == param:
            by_n[r["objects"]].append(r)
    for n, rs in sorted(by_n.items()):
        rs = sorted(rs, key=lambda r: r["value"])
        ax.errorbar([r["value"] for r in rs], [r["mean"] for r in rs], yerr=[r["se"] for r in rs],
                    marker="o", capsize=3, label=f"{n} objects")
    first = next((r for r in rows if r.get("sweep") == param), None)
    title = "" if first is None else f"{first['env']}: {method_label(first)}"
    ax.set(xlabel=param, ylabel="fractional success", ylim=(-0.02, 1.02))
    ax.set_title("\n".join(textwrap.wrap(title, 48)), fontsize=9)
    return _save(fig, path, [ax])


def _mask_image(mask: np.ndarray) -> np.ndarray:
    side = int(round(math.sqrt(mask.size)))
    if side * side != mask.size:
        raise UsageError(f"attention masks of {mask.size} tokens are not a square grid")
    return np.asarray(mask, np.float32).reshape(side, side)


def plot_graph(graph: TransitionGraph, path: str | Path, perplexity: float = 30.0, seed: int = 0,
               max_thumbnails: int = 24) -> Path:
    """Fig. 3a: t-SNE of the stored states coloured by node, with each node's mean attention mask
    drawn at the median of its points (the ``max_thumbnails`` most populated nodes)."""
    from matplotlib.offsetbox import AnnotationBbox, OffsetImage
    from sklearn.manifold import TSNE

    plt = _pyplot()
    x = graph.sample_states.astype(np.float32)
    labels = graph.sample_labels
    if len(x) < 5:
        raise UsageError("the graph stores fewer than 5 sample states; nothing to embed")
    # exact repeats (oracle masks) make t-SNE's neighbourhoods degenerate; a tiny jitter separates
    # them
    jitter = np.random.default_rng(seed).normal(0, 1e-4 * (x.std() + 1e-6), x.shape)
    x = x + jitter
    # t-SNE's neighbour search is the cost; 50 principal components keep the shape
    if x.shape[1] > 50:
        from sklearn.decomposition import PCA

        x = PCA(n_components=50, random_state=seed).fit_transform(x)
    emb = TSNE(n_components=2, perplexity=min(perplexity, (len(x) - 1) / 3), random_state=seed,
               init="pca").fit_transform(x)
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    ax.scatter(emb[:, 0], emb[:, 1], c=labels, cmap="tab20", s=6, alpha=0.7)
    nodes, counts = np.unique(labels, return_counts=True)
    for m in nodes[np.argsort(-counts)][:max_thumbnails]:
        where = np.median(emb[labels == m], axis=0)
        mask = _mask_image(graph.node_mean_attn[m])
        img = OffsetImage(mask, cmap="viridis", zoom=36.0 / mask.shape[0])  # ~36 px thumbnails
        ax.add_artist(AnnotationBbox(img, where, frameon=True, pad=0.1))
    ax.set(title=f"{graph.meta.env or ''} graph: {graph.num_nodes} nodes, t-SNE of {len(x)} "
                 f"states",
           xticks=[], yticks=[])
    return _save(fig, path)


def plot_node_masks(graph: TransitionGraph, path: str | Path, max_nodes: int = 100) -> Path:
    """Every node's mean attention mask in a grid, titled with its member count."""
    plt = _pyplot()
    m = min(graph.num_nodes, max_nodes)
    cols = min(10, m)
    rows = math.ceil(m / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(1.3 * cols, 1.45 * rows), squeeze=False)
    for k, ax in enumerate(axes.ravel()):
        ax.axis("off")
        if k < m:
            ax.imshow(_mask_image(graph.node_mean_attn[k]), cmap="viridis", vmin=0, vmax=1)
            ax.set_title(f"{k}: n={graph.node_count[k]}", fontsize=6)
    return _save(fig, path)
