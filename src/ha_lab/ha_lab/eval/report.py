"""Evaluation outputs: ``results.json`` (one list of rows), ``table.md`` laid out like the paper's
Tables 1-4 (methods x object counts, "mean ± se"), and the figures of :mod:`ha_lab.eval.plots`."""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

from ha_msgs_py.errors import UsageError
from ha_msgs_py.files import atomic_write_text, json_text, make_dir
from ha_msgs_py.provenance import provenance

from .plots import plot_success_vs_objects, plot_sweep
from .rows import ROW_KEYS, merge_rows, method_label, newly_differs

__all__ = ["format_table", "write_results", "read_results"]


def read_results(path: str | Path) -> list[dict]:
    try:
        rows = json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path} is not a results file: {exc}") from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) and set(ROW_KEYS) <= set(r)
                                             for r in rows):
        raise UsageError(f"{path} is not a list of evaluation rows")
    return rows


def format_table(rows: list[dict]) -> str:
    """Markdown: one table per (env, setting, sweep), methods (or sweep values) x object counts."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["env"], r["setting"], r.get("sweep"))].append(r)
    out = []
    for (env, setting, sweep), rs in sorted(groups.items(),
                                            key=lambda kv: tuple(str(x) for x in kv[0])):
        counts = sorted({r["objects"] for r in rs})
        first = sweep or "Method"
        title = f"**{env}**, {setting} setting" + (f", sweep over {sweep} ({method_label(rs[0])})"
                                                   if sweep else "")
        lines = [title, "", f"| {first} | " + " | ".join(str(n) for n in counts) + " |",
                 "|---|" + "---|" * len(counts)]
        names: dict[str, dict[int, dict]] = defaultdict(dict)
        for r in rs:
            names[str(r["value"]) if sweep else method_label(r)][r["objects"]] = r
        order = sorted(names, key=lambda k: float(k)) if sweep else sorted(names)
        header = lines[2:]
        lines += _cells(names, order, counts, "mean", "se")
        r0 = rs[0]
        lines += ["", f"Fractional success, mean ± standard error over {r0['seeds']} seeds of "
                      f"{r0['episodes']} "
                      f"episodes; horizon {r0['horizon']} x min steps.", ""]
        if any(newly_differs(r) for r in rs):
            lines += header + _cells(names, order, counts, "newly_satisfied", "newly_satisfied_se")
            lines += ["", "The share of the constraints unsatisfied at reset that hold at the end "
                          "(unlike fractional "
                          "success, breaking a constraint that held at reset does not lower it).",
                      ""]
        out.append("\n".join(lines))
    return "\n".join(out)


def _cells(names: dict, order: list, counts: list, mean: str, se: str) -> list[str]:
    """Table lines "| name | mean ± se | ..." of field ``mean`` (and ``se``); "–" where a row lacks
    it."""
    def cell(row: dict | None) -> str:
        return (f"{row[mean]:.2f} ± {row.get(se, 0.0):.2f}" if row is not None and mean in row
                else "–")
    return [f"| {name} | " + " | ".join(cell(names[name].get(n)) for n in counts) + " |"
            for name in order]


def write_results(rows: list[dict], out: str | Path, append: bool = False) -> list[Path]:
    """Write results.json, table.md and the figures into ``out``; returns the paths written.

    ``rows`` are new measurements: each records the git commit and the command that made it
    (:func:`ha_msgs_py.provenance.provenance`) unless it already names them; the rows already in
    results.json keep theirs.
    """
    made_by = provenance()
    rows = [made_by | r for r in rows]
    root = make_dir(out)
    path = root / "results.json"
    if append and path.exists():
        rows = merge_rows(read_results(path), rows)
    rows = sorted(rows, key=lambda r: (r["env"], r["setting"], r["method"], str(r.get("sweep")),
                                       float(r.get("value", 0) or 0), r["objects"]))
    atomic_write_text(path, json_text(rows, path, indent=2))  # a NaN is refused, never written
    atomic_write_text(root / "table.md", format_table(rows) + "\n")  # a full disk names it
    written = [path, root / "table.md"]
    if any("sweep" not in r for r in rows):
        written.append(plot_success_vs_objects(rows, root / "success_vs_objects.png"))
    for param in sorted({r["sweep"] for r in rows if "sweep" in r}):
        written.append(plot_sweep(rows, param, root / f"sweep_{param}.png"))
    return written
