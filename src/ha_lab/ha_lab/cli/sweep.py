"""``ha sweep``: one command for a declared grid over an eval or graph option (paper Fig. 7), on
any executor: one results file and the plot of mean ± s.e. against the swept value.

    ha sweep --env block-rearrange --entities dslate --data data/block-rearrange-4 \\
        --clusters 16:50:2 --seed 1 --out out/sweep
    ha sweep --env block-stack --data data/block-stack-4 \\
        --option precondition_support=0.5,0.7,0.9,1.0 --out out/support

Every ``ha eval`` flag applies. The option given two or more values (``A:B:STEP`` or
``V1,V2,...``) is swept; each other ``--option`` (and ``--clusters`` / ``--support``) of one
value is fixed for every run: a graph option for every graph built, a method option as ``ha
eval --option``. What each option changes is :mod:`ha_lab.eval.grid`'s. Writes OUT/results.json
(rows with ``sweep`` and ``value``), OUT/table.md, OUT/sweep_<option>.png and OUT/graphs/; rerun
a killed sweep to resume it.
"""
from __future__ import annotations

import argparse

from ha_msgs_py.errors import UsageError

from .eval import add_eval_flags, eval_setup, evaluate_runs


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="a grid over one eval or graph option: results and a mean ± s.e. plot",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description=__doc__.split("\n\n")[0].replace("``", ""))
    a = add_eval_flags(p, option_help=(
        "KEY=VALUES: a graph option (any ha graph build field: num_clusters, "
        "precondition_support, ...), buffer (dataset episodes), slots, action_noise, "
        "horizon_factor, setting, image_size or a method option (for ha any ControlConfig "
        "field); VALUES A:B:STEP or V1,V2,... (JSON). The one of several values is swept, "
        "the others fixed"), option_metavar="KEY=VALUES")
    a.add_argument("--clusters", default=None, metavar="VALUES",
                   help="K-means clusters of the rebuilt graphs: --option num_clusters=VALUES")
    a.add_argument("--support", default=None, metavar="VALUES",
                   help="precondition support of the rebuilt graphs: --option "
                        "precondition_support=VALUES")
    a.add_argument("--data", default=None,
                   help="the offline dataset the graphs are rebuilt from (graph options, "
                        "buffer)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from dataclasses import replace
    from pathlib import Path

    from ..eval.grid import Axis, axis_kind, axis_name, grid_runs, parse_values
    from ..eval.options import split_option

    items = [split_option(item) for item in args.option]
    items += [(k, v) for k, v in (("clusters", args.clusters), ("support", args.support))
              if v is not None]
    axes, fixed, method_options = [], {}, []
    for key, text in items:
        kind, field, typ = axis_kind(key, args.method)
        values = parse_values(key, text, typ)
        axes.append((key, kind, field, values))
        if kind == "option":
            method_options.append(f"{key}={text}")
    swept = [a for a in axes if len(a[3]) > 1] or (axes if len(axes) == 1 else [])
    if len(swept) != 1:
        several = " and ".join(a[0] for a in swept)
        raise UsageError(f"ha sweep sweeps one option, and {several} have several values"
                         if swept else "ha sweep needs one option of two or more values: "
                         "--option KEY=VALUES, --clusters or --support")
    key, kind, field, values = swept[0]
    for k, kd, f, vs in axes:
        if k != key and kd == "buffer":
            raise UsageError("buffer is swept, not fixed: give every episode with --data")
        if k != key:
            fixed.setdefault(kd, {})[f] = vs[0]
    args.option = [o for o in method_options if o.split("=")[0] != key]
    spec, config, base = eval_setup(args)
    spec = replace(spec, **fixed.get("spec", {}))
    config = replace(config, **fixed.get("eval", {}))
    graph_options = fixed.get("graph", {})
    if graph_options:  # rows of another fixed graph are another measurement
        variant = [base.get("variant")] + [f"{k}={v}" for k, v in sorted(graph_options.items())]
        base["variant"] = ",".join(v for v in variant if v)
    axis = Axis(axis_name(kind, field), kind, field, values)

    def runs(executor):
        for extra, s, c in grid_runs(axis, spec, config, Path(args.out), data=args.data,
                                     graph_options=graph_options, executor=executor):
            yield base | extra, s, c
    return evaluate_runs(args, runs)

