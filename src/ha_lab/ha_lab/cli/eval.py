"""``ha eval``: the paper's evaluation protocol for any registered method (Fig. 4, Tables 1-4),
with the analyses of Fig. 7 (sweeps) and Fig. 8 (action noise, horizon)."""
from __future__ import annotations

import argparse
import json

from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import add_flags, bounded_float, bounded_int, flag_values
from ha_msgs_py.vocabulary import EDGE_ACTIONS, FALLBACKS, PRESETS, SAMPLES

from ..eval.config import ANALYSES, EvalConfig
from ..eval.methods import MethodSpec

#: the MethodSpec fields that are not flags of their own name
_NOT_FLAGS = ("name", "options")

_CONTROL_FLAGS = ("sample", "edge_action", "fallback", "use_preconditions", "bind_tolerance")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval", help="evaluate a method: mean ± s.e. of fractional success over seeds",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Runs --seeds x --episodes episodes per object count (episode seeds derive "
                    "from --seed, so runs are reproducible whatever --workers is) and writes "
                    "OUT/results.json, OUT/table.md and OUT/success_vs_objects.png.")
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
    g.add_argument("--option", action="append", default=[], metavar="KEY=JSON",
                   help="a method option, a JSON value of the option's type (bare text for a "
                        "string option); for ha any ControlConfig field, e.g. --option "
                        "free_destination=false (False is refused: not JSON)")
    a = p.add_argument_group("analyses (paper Fig. 7 and Fig. 8)")
    add_flags(p, EvalConfig, groups={ANALYSES: a}, defaults=True)  # every EvalConfig field
    a.add_argument("--sweep", choices=("clusters", "buffer", "slots"), default=None,
                   help="Fig. 7: rebuild the graph per --values (clusters; buffer = dataset "
                        "episodes, "
                        "both need --data) or vary the slots K")
    a.add_argument("--values", type=bounded_int(1, 10**9), nargs="+", default=None,
                   help="values of the swept parameter")
    a.add_argument("--data", default=None, help="dataset for --sweep clusters|buffer")
    p.set_defaults(func=_run)


#: the declared types of the other methods' options (ha's are ControlConfig's field types)
OPTION_TYPES = {"threads": int, "compile": bool, "mgs_graph": str}


def _options(args) -> dict:
    """``--option KEY=JSON`` as a dict: each value JSON (a string option may also be bare text)
    and of its option's declared type, so that ``free_destination=False`` (not JSON) is refused
    rather than kept as a truthy string."""
    pairs = []
    for item in args.option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--option needs KEY=JSON, got {item!r}")
        pairs.append((key, value))
    types = dict(OPTION_TYPES)
    if args.method == "ha":  # --option KEY=JSON sets any ControlConfig field for ha
        import typing
        from dataclasses import fields

        from ha_planner.control import ControlConfig

        hints = typing.get_type_hints(ControlConfig)
        types = {f.name: hints[f.name] for f in fields(ControlConfig)}
        bad = sorted({k for k, _ in pairs} - set(types))
        if bad:
            raise UsageError(f"unknown ha control option(s) {bad}; known: {sorted(types)}")
    opts = {key: parse_option(key, value, types.get(key)) for key, value in pairs}
    if args.method == "ha":
        control = opts | {k: getattr(args, k) for k in _CONTROL_FLAGS
                          if getattr(args, k) is not None}
        opts = {"preset": args.preset, "control": control}
    return opts


def _no_constant(name: str):
    raise ValueError(f"{name} is not a finite number")


def parse_option(key: str, text: str, kind=None):
    """One ``--option`` value: JSON (NaN and infinities refused), bare text only where ``kind``
    admits a string, and of type ``kind`` (``bool``, ``int``, ``float``, ``str``, ``X | None``;
    None: any JSON value)."""
    import math
    import typing

    allowed = tuple(typing.get_args(kind)) or (kind,) if kind is not None else ()
    try:
        value = json.loads(text, parse_constant=_no_constant)
    except ValueError as exc:
        if str in allowed:
            return text
        hint = (f" (JSON spells it {text.lower()})" if text in ("True", "False")
                else " (JSON spells it null)" if text == "None" else "")
        reason = str(exc) if "finite" in str(exc) else "not JSON"
        raise UsageError(f"--option {key}={text}: {reason}{hint}; give a JSON value, e.g. true, "
                         f"3, 0.5, \"text\"") from None
    if isinstance(value, float) and not math.isfinite(value):  # 1e999 parses as inf
        raise UsageError(f"--option {key}={text}: not a finite number")
    if allowed and not any(_is_kind(value, k) for k in allowed):
        names = " or ".join("null" if k is type(None) else k.__name__ for k in allowed)
        raise UsageError(f"--option {key} must be {names}, got {text}")
    return value


def _is_kind(value, kind) -> bool:
    if kind is type(None):
        return value is None
    if isinstance(value, bool) or kind is bool:
        return isinstance(value, bool) and kind is bool
    return isinstance(value, (int, float)) if kind is float else isinstance(value, kind)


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


def _sweep_specs(args, spec, out):
    """(extra row fields, MethodSpec) per swept value; graphs for clusters/buffer go to
    OUT/graphs/."""
    from dataclasses import replace

    if args.values is None:
        raise UsageError("--sweep needs --values")
    shared = None  # a clusters sweep clusters the same entities each time: read (encode) them once
    for v in args.values:
        extra = {"sweep": args.sweep, "value": v}
        if args.sweep == "slots":
            yield extra, replace(spec, num_slots=v)
            continue
        if args.data is None:
            raise UsageError(f"--sweep {args.sweep} needs --data to rebuild the graph")
        if args.sweep == "clusters":
            chunks = shared = shared or _sweep_chunks(args, None)
        else:
            chunks = _sweep_chunks(args, v)
        yield extra, replace(spec, graph=str(_sweep_graph(args, v, out, chunks)))


def _sweep_chunks(args, episodes: int | None):
    from ha_sim_bridge.dataset import OfflineDataset

    from ..eval.entity_sources import dataset_chunks

    return dataset_chunks(OfflineDataset(args.data), args.entities, args.num_slots,
                          args.checkpoint, max_episodes=episodes)


def _sweep_graph(args, value: int, out, chunks):
    from pathlib import Path

    from ha_planner.build import build_graph
    from ha_planner.graph_files import save_graph
    from ha_planner.graph_meta import GraphConfig

    clusters = value if args.sweep == "clusters" else None
    config = GraphConfig.for_env(args.env, num_clusters=clusters)
    path = out / "graphs" / f"{args.sweep}-{value}"
    meta = {"env": args.env, "entities": args.entities, "data": str(Path(args.data))}
    save_graph(build_graph(chunks, config, meta), path)
    return path


def _run(args) -> int:
    import time
    from pathlib import Path

    from ..eval.harness import evaluate
    from ..eval.report import write_results

    out = Path(args.out)
    spec = MethodSpec(args.method, options=_options(args),
                      **flag_values(args, MethodSpec, skip=_NOT_FLAGS))
    config = EvalConfig(**flag_values(args, EvalConfig))
    base = {"preset": args.preset} if args.method == "ha" else {}
    if variant := row_variant(spec):
        base["variant"] = variant
    t0 = time.perf_counter()
    runs = _sweep_specs(args, spec, out) if args.sweep else [({}, spec)]
    rows = []
    for extra, s in runs:
        rows += evaluate(s, config, base | extra)
    for path in write_results(rows, out, append=args.append):
        print(f"wrote {path}")
    for r in rows:
        print(f"{r['env']} {r['method']} ({r['entities']}) {r['setting']} n={r['objects']}"
              + (f" {r['sweep']}={r['value']}" if "sweep" in r else "")
              + f": {r['mean']:.3f} ± {r['se']:.3f}")
    print(f"total {time.perf_counter() - t0:.1f} s")
    return 0
