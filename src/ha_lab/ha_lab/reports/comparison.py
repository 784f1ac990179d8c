"""HA and the baselines next to the paper's Tables 1-4, with the wall time per episode.

``ha eval ... --append`` already merges every method's rows into one ``results.json``,
``table.md`` and ``success_vs_objects.png`` (:mod:`ha_lab.eval.report`). This adds the
comparison with the paper: one markdown table per (env, setting), a row per method in the
paper's order (:data:`ha_lab.eval.methods.METHOD_ORDER`), each cell "ours (paper ...)", and the
seconds per episode (the CPU seconds per episode the harness records, or for older rows ``wall_s``
times ``workers`` over the episodes; the paper's budget comparison is HA 20 min vs MPC 11 h per
100 episodes, §3), plus a compact plot of
mean ± standard error against the number of objects, one curve per method and entity source,
with the paper's curves dashed (as Fig. 4).
"""
from __future__ import annotations

import csv
import os
from collections import defaultdict
from pathlib import Path

from ha_msgs_py.files import atomic_write_text, make_dir

from ..eval.methods import METHOD_ORDER
from ..eval.rows import row_extras

__all__ = ["PAPER", "PAPER_OBJECTS", "combine", "markdown_tables", "write_comparison"]

PAPER_OBJECTS = (4, 5, 6, 7)


def _paper_tables(path: Path) -> dict:
    """``data/paper_tables.csv``: {(env, setting): {method: [(mean, se) per PAPER_OBJECTS]}}."""
    rows = csv.DictReader(line for line in path.read_text().splitlines()
                          if not line.startswith("#"))
    out: dict = {}
    for r in rows:
        out.setdefault((r["env"], r["setting"]), {})[r["method"]] = [
            (float(r[f"mean_{n}"]), float(r[f"se_{n}"])) for n in PAPER_OBJECTS]
    return out


#: the paper's Tables 1-4 (mean, se) for 4..7 objects; keys (env, setting) use this project's
#: env names
PAPER = _paper_tables(Path(__file__).resolve().parents[1] / "data" / "paper_tables.csv")
_LABEL = {"ha": "HA (ours)", "rand": "Rand", "mpc": "MPC", "mgs": "MGS", "iql": "IQL", "bc": "BC"}


# these never use entities, whatever the run's entities flag
_PIXEL_METHODS = ("rand", "bc", "iql")


def _label(method: str, entities: str, variant: str = "") -> str:
    name = _LABEL.get(method, method)
    name = name if method in _PIXEL_METHODS else f"{name} [{entities}]"
    return f"{name} *{variant}*" if variant else name


def combine(rows: list[dict]) -> dict:
    """{(env, setting): {(method, entities, variant): {objects: row}}}; a later row replaces an
    earlier one.

    ``variant`` names what else sets the row apart (:func:`ha_lab.eval.rows.row_extras`: a
    non-paper preset, the harness's variant of graph / checkpoint / option, action noise, horizon;
    "" if none), so e.g. an ``--preset extended`` run gets its own row instead of replacing Alg.
    2's.
    """
    out: dict = defaultdict(lambda: defaultdict(dict))
    for r in rows:
        extras = row_extras(r).items()
        variant = ", ".join(str(v) if k == "variant" else f"{k} {v}" for k, v in extras)
        key = (r["method"], r["entities"], variant)
        out[(r["env"], r["setting"])][key][int(r["objects"])] = r
    return out


def _order(key: tuple[str, str, str]) -> tuple[int, str, str]:
    method, entities, variant = key
    rank = METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER)
    return rank, entities, variant


def markdown_tables(rows: list[dict]) -> str:
    """One table per (env, setting): our mean ± se per object count, the paper's, and s/episode."""
    parts = []
    for (env, setting), methods in sorted(combine(rows).items()):
        objects = sorted({n for per in methods.values() for n in per})
        paper = PAPER.get((env, setting), {})
        head = ["method", *(f"{n} objects" for n in objects), "episodes x seeds", "s / episode"]
        lines = [f"### {env}, {setting} setting", "", "| " + " | ".join(head) + " |",
                 "|" + "---|" * len(head)]
        for key in sorted(methods, key=_order):
            per = methods[key]
            cells = []
            for n in objects:
                r = per.get(n)
                cell = f"{r['mean']:.3f} ± {r['se']:.3f}" if r else "–"
                ref = paper.get(key[0])
                if r and ref and n in PAPER_OBJECTS:
                    cell += f" (paper {ref[PAPER_OBJECTS.index(n)][0]:.2f})"
                cells.append(cell)
            counts = sorted({f"{r['episodes']} x {r['seeds']}" for r in per.values()})
            eps = sum(r["episodes"] * r["seeds"] for r in per.values())
            # one measure per cell, never a mix
            cpu = all("episode_cpu_s" in r for r in per.values())
            wall = sum(_episode_seconds(r, cpu) * r["episodes"] * r["seeds"]
                       for r in per.values()) / max(eps, 1)
            lines.append(f"| {_label(*key)} | " + " | ".join(cells)
                         + f" | {', '.join(counts)} | {wall:.2f} |")
        parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"


def _episode_seconds(row: dict, cpu: bool) -> float:
    """Seconds per episode: the CPU seconds the harness measured per episode (``episode_cpu_s``)
    with ``cpu``, else the row's ``wall_s`` (all its episodes, run by ``workers`` processes at
    once)."""
    if cpu:
        return float(row["episode_cpu_s"])
    return row.get("wall_s", 0.0) * row.get("workers", 1) / max(row["episodes"] * row["seeds"], 1)


def plot_comparison(rows: list[dict], path: str | os.PathLike) -> Path:
    """Ours (solid) and the paper's (dashed, same colour) mean ± se against the number of
    objects."""
    import matplotlib

    from ..eval.plots import save_png

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = sorted(combine(rows).items())
    fig, axes = plt.subplots(1, max(len(groups), 1), figsize=(6.5 * max(len(groups), 1), 4.2),
                             squeeze=False)
    for ax, ((env, setting), methods) in zip(axes[0], groups):
        paper = PAPER.get((env, setting), {})
        for i, key in enumerate(sorted(methods, key=_order)):
            per, colour = methods[key], f"C{i % 10}"
            ns = sorted(per)
            ax.errorbar(ns, [per[n]["mean"] for n in ns], yerr=[per[n]["se"] for n in ns],
                        marker="o", ms=4, capsize=3, color=colour, label=_label(*key))
            # the paper used dSLATE
            if key[0] in paper and (key[0] in _PIXEL_METHODS or key[1] == "dslate"):
                ax.plot(PAPER_OBJECTS, [m for m, _ in paper[key[0]]], ls="--", lw=1, color=colour,
                        alpha=0.6)
        ax.set(title=f"{env} ({setting}); dashed: paper", xlabel="objects",
               ylabel="fractional success",
               ylim=(-0.02, 1.02), xticks=sorted({n for per in methods.values() for n in per}))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="center right")
    fig.tight_layout()
    path = Path(path)
    make_dir(path.parent)
    try:
        save_png(fig, path)
    finally:
        plt.close(fig)
    return path


def write_comparison(rows: list[dict], path: str | os.PathLike) -> Path:
    """Write :func:`markdown_tables` to ``path`` (e.g. ``OUT/comparison.md``) and the plot next to
    it (same name, ``.png``)."""
    path = Path(path)
    make_dir(path.parent)
    plot_comparison(rows, path.with_suffix(".png"))
    atomic_write_text(path, "HA and the baselines against the paper (cells: ours (paper)); s / "
                      "episode is the CPU time per episode on this machine where every row of a "
                      "method measured it (rows since 2026-12-16), else its wall time x worker "
                      "processes per episode.\n\n" + markdown_tables(rows))
    return path
