"""``ha eval``: the paper's evaluation protocol for any registered method (Fig. 4, Tables 1-4),
with the analyses of Fig. 7 (sweeps) and Fig. 8 (action noise, horizon)."""
from __future__ import annotations

import argparse

from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import add_flags, bounded_float, bounded_int, flag_values
from ha_msgs_py.vocabulary import EDGE_ACTIONS, FALLBACKS, PRESETS, SAMPLES

from ..eval.config import ANALYSES, EvalConfig
from ..eval.methods import MethodSpec
from ..eval.options import option_types, parse_option, split_option
from .execution import add_executor_flags

#: the MethodSpec fields that are not flags of their own name
_NOT_FLAGS = ("name", "options")

_CONTROL_FLAGS = ("sample", "edge_action", "fallback", "use_preconditions", "bind_tolerance")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval", help="evaluate a method: mean ± s.e. of fractional success over seeds",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Runs --seeds x --episodes episodes per object count (episode seeds derive "
                    "from --seed, so runs are reproducible whatever --workers or --executor "
                    "is) and writes OUT/results.json, OUT/table.md and "
                    "OUT/success_vs_objects.png. Rerun a killed command to resume it.")
    a = add_eval_flags(p)
    a.add_argument("--sweep", choices=("clusters", "buffer", "slots"), default=None,
                   help="Fig. 7: rebuild the graph per --values (clusters; buffer = dataset "
                        "episodes, both need --data) or vary the slots K (ha sweep sweeps any "
                        "option)")
    a.add_argument("--values", type=bounded_int(1, 10**9), nargs="+", default=None,
                   help="values of the swept parameter")
    a.add_argument("--data", default=None, help="dataset for --sweep clusters|buffer")
    p.set_defaults(func=_run)


def add_eval_flags(p, option_help: str | None = None, option_metavar: str = "KEY=JSON"):
    """``ha eval``'s flags (and ``ha sweep``'s): the method, MethodSpec's and EvalConfig's fields,
    the ha control flags, ``--option`` and the executor's; returns the analyses group."""
    p.add_argument("--method", default="ha",
                   help="ha | rand | bc | iql | mpc | mgs (registered methods)")
    add_flags(p, MethodSpec, defaults=True, skip=_NOT_FLAGS)  # env, entities, graph, ...
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--append", action="store_true",
                   help="merge into OUT/results.json instead of replacing it")
    g = p.add_argument_group("ha control (Alg. 2; defaults are the paper's)")
    g.add_argument("--preset", choices=PRESETS, default=PRESETS[0],
                   help="extended: regressed edge actions, support/free-destination/settled "
                        "filters and "
                        "the make-room fallback (control.py)")
    g.add_argument("--sample", choices=SAMPLES, default=None,
                   help="select-constraint sampling (paper: categorical over state distances)")
    g.add_argument("--edge-action", choices=EDGE_ACTIONS, default=None,
                   help="last: the overwritten a_t (paper); factored/regressed: pick from node i, "
                        "place from node j")
    g.add_argument("--fallback", choices=FALLBACKS, default=None,
                   help="when no transition is possible (paper: random action)")
    g.add_argument("--preconditions", dest="use_preconditions",
                   action=argparse.BooleanOptionalAction,
                   default=None, help="filter by preconditions (paper: block-stack only)")
    g.add_argument("--bind-tolerance", type=bounded_float(0.0, above=True), default=None,
                   help="ignore entities farther than this x node radius from every node (paper: "
                        "bind all)")
    g.add_argument("--option", action="append", default=[], metavar=option_metavar,
                   help=option_help or "a method option, a JSON value of the option's type "
                        "(bare text for a string option); for ha any ControlConfig field, e.g. "
                        "--option free_destination=false (False is refused: not JSON)")
    a = p.add_argument_group("analyses (paper Fig. 7 and Fig. 8)")
    add_flags(p, EvalConfig, groups={ANALYSES: a}, defaults=True)  # every EvalConfig field
    add_executor_flags(p)
    return a


def _options(args) -> dict:
    """``--option KEY=JSON`` as a dict: each value JSON (a string option may also be bare text)
    and of its option's declared type, so that ``free_destination=False`` (not JSON) is refused
    rather than kept as a truthy string."""
    pairs = [split_option(item) for item in args.option]
    types = option_types(args.method)
    if types is not None:  # for ha: any ControlConfig field
        bad = sorted({k for k, _ in pairs} - set(types))
        if bad:
            what = "control option(s)" if args.method == "ha" else "option(s)"
            raise UsageError(f"unknown {args.method} {what} {bad}; known: "
                             f"{sorted(types) or 'none'}")
    opts = {key: parse_option(key, value, (types or {}).get(key)) for key, value in pairs}
    if args.method == "ha":
        control = opts | {k: getattr(args, k) for k in _CONTROL_FLAGS
                          if getattr(args, k) is not None}
        opts = {"preset": args.preset, "control": control}
    return opts


def row_variant(spec) -> str | None:
    """What a row's ``variant`` says of ``spec``: its options (bar :data:`SPEED_OPTIONS`, which
    change how fast, not what) and a graph given by path, or None for the defaults."""
    from pathlib import Path

    from ..eval.methods import SPEED_OPTIONS

    variant = [f"{k}={v}" for k, v in sorted(spec.options.get("control", {}).items())]
    variant += [f"{k}={v}" for k, v in sorted(spec.options.items())
                if k not in ("control", "preset", *SPEED_OPTIONS)]
    if spec.graph:
        variant.append(f"graph={Path(spec.graph).name}")
    return ",".join(variant) or None


def eval_setup(args, options: dict | None = None) -> tuple[MethodSpec, EvalConfig, dict]:
    """The flags' MethodSpec (``options``: the method options, default ``--option``'s), EvalConfig
    and the fields every row takes (the preset, the variant)."""
    spec = MethodSpec(args.method, options=_options(args) if options is None else options,
                      **flag_values(args, MethodSpec, skip=_NOT_FLAGS))
    config = EvalConfig(**flag_values(args, EvalConfig))
    base = {"preset": args.preset} if args.method == "ha" else {}
    if variant := row_variant(spec):
        base["variant"] = variant
    return spec, config, base


def evaluate_runs(args, make_runs) -> int:
    """Evaluate each (extra row fields, spec, config) that ``make_runs(executor)`` yields on the
    flags' executor, write OUT's results (merged with ``--append``) and print the rows.
    Finished units wait in OUT/.units until the results are written, so the same command
    resumes a killed run."""
    import shutil
    import time

    from ha_msgs_py.files import make_dir

    from ..eval.harness import evaluate
    from ..eval.report import write_results
    from .execution import executor_from, unit_store

    t0 = time.perf_counter()
    out = make_dir(args.out)  # an --out that cannot be a directory is named before any unit runs
    rows = []
    executor = executor_from(args, args.workers)
    try:
        for extra, spec, config in make_runs(executor):
            rows += evaluate(spec, config, extra, executor=executor, store=unit_store(out))
    finally:
        executor.close()
    for path in write_results(rows, out, append=args.append):
        print(f"wrote {path}")
    shutil.rmtree(unit_store(out), ignore_errors=True)
    for r in rows:
        print(f"{r['env']} {r['method']} ({r['entities']}) {r['setting']} n={r['objects']}"
              + (f" {r['sweep']}={r['value']}" if "sweep" in r else "")
              + f": {r['mean']:.3f} ± {r['se']:.3f}")
    print(f"total {time.perf_counter() - t0:.1f} s")
    return 0


def _run(args) -> int:
    from pathlib import Path

    from ..eval.grid import grid_runs, make_axis

    spec, config, base = eval_setup(args)
    if args.sweep is None:
        return evaluate_runs(args, lambda executor: [(base, spec, config)])
    if args.values is None:
        raise UsageError("--sweep needs --values")
    axis = make_axis(args.sweep, ",".join(map(str, args.values)), args.method)

    def runs(executor):
        for extra, s, c in grid_runs(axis, spec, config, Path(args.out), data=args.data,
                                     executor=executor):
            yield base | extra, s, c
    return evaluate_runs(args, runs)
