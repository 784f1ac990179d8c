"""An error budget of dSLATE control against oracle control on the same states (run by hand).

    taskset -c 0 .venv/bin/python benchmarks/bench_error_budget.py --env block-stack \\
        [--presets extended paper] [--objects 4 7] [--episodes 20] [--seed 1] [--threads 1] \\
        [--graph DIR --label NAME]

Issue #26 item 1. For each preset and object count, ``--episodes`` tasks of ``--seed`` (the
reset seeds of ``ha eval --seed 1``, seed index 0) run HA on the shipped dSLATE checkpoint and
graph; at every step the same simulator state is also explained (``HAPolicy.explain``), as a
shadow that never acts, by HA on oracle entities with the shipped oracle graph. Each dSLATE step
is scored by :func:`ha_lab.budget.attribution.attribute`: ``same`` (its move is one the oracle
could make: the same object picked, landing on the same cell / column / within goal_threshold,
or both refused), the first stage whose output differs (align, bind-current, bind-goal,
select-constraint, filter, edge-action, fallback), or ``no-reference`` (the oracle itself falls
back to a random action).
The same tasks also run with oracle entities alone, for the two success rates.

Writes ``benchmarks/results/error-budget-<env>.json`` and ``.md`` (shares of the differing
steps per stage, per preset and object count; the summary on top names the largest stage).
``--transplant-preconditions`` is a diagnostic, not a fix: the dSLATE graph gets the oracle
graph's preconditions, carried over by node place
(``ha_lab.budget.episodes.transplant_preconditions``), and the files are
``error-budget-<env>-transplanted.*``. ``--render JSON`` rewrites the ``.md`` beside a results
JSON from it alone; ``--note TEXT`` (with a run or ``--render``) keeps a reading of the table,
written under the generated summary.
"""
from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import tempfile
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path

from ha_lab.budget.attribution import STAGES
from ha_lab.budget.episodes import run_cell, transplant_preconditions
from ha_msgs_py.fields import doc_summary
from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance

RESULTS = Path(__file__).resolve().parent / "results"
ENVS = ("block-rearrange", "block-stack", "tabletop-rearrange", "tabletop-rearrange-continuous")


def shares(cell: dict) -> dict[str, float]:
    """Share of each stage among the steps that differ (no-reference and same excluded)."""
    wrong = sum(cell["outcomes"].get(s, 0) for s in STAGES)
    return {s: (cell["outcomes"].get(s, 0) / wrong if wrong else 0.0) for s in STAGES}


def summary(cells: list[dict]) -> list[str]:
    lines = []
    for preset in dict.fromkeys(c["preset"] for c in cells):
        mine = [c for c in cells if c["preset"] == preset]
        total = Counter()
        for c in mine:
            total.update({s: c["outcomes"].get(s, 0) for s in STAGES})
        wrong = sum(total.values())
        steps = sum(c["steps"] for c in mine)
        if not wrong:
            lines.append(f"* `{preset}`: no dSLATE step differs from the oracle's in {steps}.")
            continue
        ranked = [(s, n) for s, n in total.most_common() if n]
        top = ", ".join(f"{s} {n / wrong:.0%}" for s, n in ranked[:3])
        details = Counter()
        for c in mine:
            details.update({k: v for k, v in c["details"].items()
                            if k.startswith(ranked[0][0] + ":")})
        why = (f" Its commonest detail: {details.most_common(1)[0][0]} "
               f"({details.most_common(1)[0][1]} steps)." if details else "")
        lacking = sum(v for k, v in details.items() if "fewer" in k)
        if lacking:
            why += (f" In {lacking} of its {total[ranked[0][0]]} steps the dSLATE graph keeps "
                    "fewer preconditions than the oracle's for the nodes involved.")
        lines.append(f"* `{preset}`: {wrong} of {steps} dSLATE steps ({wrong / steps:.0%}) differ "
                     f"from every move the oracle could make; the largest source is "
                     f"**{ranked[0][0]}** ({top}).{why}")
    gr = cells[0]["graphs"]
    lines.append("* Graphs: " + "; ".join(
        f"{k} {v['nodes']} nodes, {v['precondition_entries']} precondition entries on "
        f"{v['nodes_with_preconditions']} nodes" for k, v in gr.items()) + ".")
    return lines


def markdown(r: dict) -> str:
    title = r["env"] + (f", {r['dslate_graph']}" if "dslate_graph" in r else "")
    note = [r["note"], ""] if r.get("note") else []
    which = "the graph named in the title" if "dslate_graph" in r else "graph"
    out = [f"# Error budget, {title} ({r['date']})", "",
           "## Summary (generated from the table below)", "", *summary(r["cells"]), "", *note,
           f"Shipped dSLATE checkpoint and {which} against the shipped oracle graph on the same "
           f"states; `--seed {r['seed']}` tasks, {r['machine']}. A step *differs* when its move "
           "(object picked, where it lands: cell / column / within goal_threshold, or refused) is "
           "none of the oracle's possible moves; it goes to the first stage whose output differs "
           "(`src/ha_lab/ha_lab/budget/attribution.py`). Shares are of the differing steps; "
           "`no-ref`: the oracle itself falls back to a random action (not scored).", "",
           "| preset | objects | episodes | success dSLATE / oracle | steps | differ | "
           + " | ".join(STAGES) + " | no-ref |",
           "|" + "---|" * (len(STAGES) + 7)]
    for c in r["cells"]:
        sh = shares(c)
        differ = sum(c["outcomes"].get(s, 0) for s in STAGES)
        success = f"{c['dslate_fractional_success']:.2f} / {c['oracle_fractional_success']:.2f}"
        out.append(f"| {c['preset']} | {c['objects']} | {c['episodes']} | {success} | "
                   f"{c['steps']} | {differ} | "
                   + " | ".join(f"{sh[s]:.2f} ({c['outcomes'].get(s, 0)})" for s in STAGES)
                   + f" | {c['outcomes'].get('no-reference', 0)} |")
    out += ["", "## Details", "",
            "Per cell: the differing steps that carry a detail (the other ones are counted in "
            "the table alone), by stage and detail (filter: the oracle tests that "
            "reject the move, and what the dSLATE graph lacks; edge-action: a pick of another "
            "object, a landing elsewhere or one the env refuses; a dSLATE fallback where the "
            "oracle had constraints), then the step sources (dSLATE decision / oracle "
            "reference: edge, room = make-room, random).", ""]
    for c in r["cells"]:
        out.append(f"* {c['preset']}, {c['objects']} objects: "
                   + "; ".join(f"{k} {v}" for k, v in c["sources_dslate_oracle"].items()))
        out += [f"  * {k}: {v}" for k, v in sorted(c["details"].items(), key=lambda kv: -kv[1])]
    return "\n".join(out) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("--env", choices=ENVS)
    parser.add_argument("--render", type=Path, default=None, metavar="JSON",
                        help="rewrite the .md beside an error-budget JSON from it, run nothing")
    parser.add_argument("--presets", nargs="+", default=["extended", "paper"])
    parser.add_argument("--objects", nargs="+", type=int, default=[4, 7])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--transplant-preconditions", action="store_true")
    parser.add_argument("--graph", default=None, metavar="DIR",
                        help="a dSLATE graph directory in place of the shipped one (files "
                             "error-budget-<env>-<--label>.*)")
    parser.add_argument("--label", default=None, help="with --graph: the files' suffix")
    parser.add_argument("--note", default=None,
                        help="a reading written under the summary (kept in the JSON)")
    args = parser.parse_args()
    if args.render is not None:
        r = json.loads(args.render.read_text())
        if args.note is not None:
            r["note"] = args.note
            write_json(args.render, r)
        args.render.with_suffix(".md").write_text(markdown(r))
        return
    if args.env is None:
        parser.error("--env is required (or --render)")
    import torch

    torch.set_num_threads(args.threads)
    r = {"env": args.env, "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
         "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
                    f"{args.threads} thread(s)", "seed": args.seed, "cells": [],
         "note": args.note or ""}
    graph, tmp, name = None, None, f"error-budget-{args.env}"
    if args.transplant_preconditions:
        graph, tmp, name = _transplanted(args.env), True, name + "-transplanted"
        r["dslate_graph"] = "dSLATE graph with the oracle's preconditions (a diagnostic)"
    elif args.graph is not None:
        if not args.label:
            parser.error("--graph needs --label (the files' suffix)")
        graph, name = args.graph, f"{name}-{args.label}"
        r["dslate_graph"] = f"dSLATE graph {args.graph}"
    with torch.inference_mode():
        for preset in args.presets:
            for n in args.objects:
                cell = run_cell(args.env, preset, n, args.episodes, args.seed, graph)
                print(f"{preset} n={n}: {cell['outcomes']} "
                      f"success {cell['dslate_fractional_success']} / "
                      f"{cell['oracle_fractional_success']} ({cell['cpu_s']} s)",
                      file=sys.stderr, flush=True)
                r["cells"].append(cell)
    text = markdown(r)
    RESULTS.mkdir(parents=True, exist_ok=True)
    r["provenance"] = provenance()
    write_json(RESULTS / f"{name}.json", r)
    (RESULTS / f"{name}.md").write_text(text)
    if tmp:
        shutil.rmtree(Path(graph).parent)
    print(text)  # after the files: a closed pipe (| head) loses nothing


def _transplanted(env_name: str) -> str:
    """A temporary directory holding the dSLATE graph with the oracle's preconditions."""
    from ha_planner.graph_files import load_graph, save_graph
    from ha_planner.shipped import default_graph_dir
    from ha_sim_bridge.envs import make_env

    env = make_env(env_name, num_objects=4)
    try:
        d, o = (load_graph(default_graph_dir(env_name, k), env_name) for k in ("dslate", "oracle"))
        out = Path(tempfile.mkdtemp(prefix="budget-")) / "graph"
        save_graph(transplant_preconditions(d, o, env), out)
    finally:
        env.close()
    return str(out)


if __name__ == "__main__":
    main()
