"""A sweep's grid (paper Fig. 7): one option of the graph or of the evaluation over a list of
values, each value one ``evaluate`` whose rows carry ``sweep`` (the option) and ``value``.

What an option is decides what a value changes (:func:`axis_kind`):

* ``graph``: a :class:`~ha_planner.graph_meta.GraphConfig` field (``clusters``, ``support``, ...):
  the graph is rebuilt per value from the dataset, whose entities are read (dSLATE: encoded, on
  the executor) once for all values; graphs go to ``OUT/graphs/<option>-<value>``, and a resumed
  sweep keeps one that was built from the same data with the same config;
* ``buffer``: the graph rebuilt from the first ``value`` episodes of the dataset;
* ``spec``: ``slots`` (K); ``eval``: ``action_noise``, ``horizon_factor``, ``setting``,
  ``image_size``;
* ``option``: a method option (for ha any ``ControlConfig`` field).

Values are ``A:B:STEP`` (numbers from A to B inclusive) or ``V1,V2,...`` (JSON values, bare text
for a string option), each checked against the option's type.
"""
from __future__ import annotations

import typing
from collections.abc import Iterator
from dataclasses import dataclass, fields, replace
from pathlib import Path

from ha_msgs_py.errors import UsageError
from ha_planner.graph_meta import GraphConfig

from .config import EvalConfig
from .methods import MethodSpec
from .options import option_types, parse_option

__all__ = ["Axis", "EVAL_AXES", "axis_kind", "axis_name", "parse_values", "make_axis",
           "grid_runs"]

#: the EvalConfig fields a sweep may vary
EVAL_AXES = ("action_noise", "horizon_factor", "setting", "image_size")


@dataclass(frozen=True)
class Axis:
    """``name`` (the rows' ``sweep``) over ``values``; ``kind`` and ``field``: what it sets."""

    name: str
    kind: str
    field: str
    values: tuple


def _aliases(cls) -> dict[str, str]:
    """Every field of ``cls`` and its short flag names (``clusters``) -> the field."""
    out = {}
    for f in fields(cls):
        out[f.name] = f.name
        aliases = f.metadata.get("aliases", ())
        out.update({a.lstrip("-").replace("-", "_"): f.name for a in aliases})
    return out


def _short(cls, field: str) -> str:
    """A field's shortest name (``num_clusters`` -> ``clusters``): the rows' ``sweep``."""
    names = [k for k, v in _aliases(cls).items() if v == field]
    return min(names, key=len)


def axis_kind(key: str, method: str) -> tuple[str, str, object]:
    """(kind, field, type) of the option ``key`` for ``method``; a UsageError naming the known
    ones."""
    if key == "buffer":
        return "buffer", "buffer", int
    graph = _aliases(GraphConfig)
    if key in graph:
        return "graph", graph[key], typing.get_type_hints(GraphConfig)[graph[key]]
    if key in ("slots", "num_slots"):
        return "spec", "num_slots", typing.get_type_hints(MethodSpec)["num_slots"]
    if key in EVAL_AXES:
        return "eval", key, typing.get_type_hints(EvalConfig)[key]
    types = option_types(method) or {}
    if key in types:
        return "option", key, types[key]
    known = ["buffer", "slots", *EVAL_AXES, *sorted(graph), *sorted(types)]
    raise UsageError(f"cannot sweep {key!r} for {method}; options: {', '.join(known)}")


def parse_values(key: str, text: str, kind) -> tuple:
    """``A:B:STEP`` or ``V1,V2,...`` as values of type ``kind`` (see the module doc); a whole
    number given for a float option is a float."""
    floats = float in (typing.get_args(kind) or (kind,))
    return tuple(float(v) if floats and type(v) is int else v
                 for v in _values(key, text, kind))


def _values(key: str, text: str, kind) -> tuple:
    parts = text.split(":")
    if len(parts) == 3:
        lo, hi, step = (parse_option(key, p, float) for p in parts)
        if step <= 0 or hi < lo:
            raise UsageError(f"{key}={text}: need A <= B and STEP > 0 in A:B:STEP")
        count = int((hi - lo) / step + 1e-9) + 1
        whole = all(float(p).is_integer() for p in (lo, hi, step)) and kind is not float
        values = [lo + i * step for i in range(count)]
        values = [int(v) if whole else round(v, 10) for v in values]
        return tuple(parse_option(key, str(v), kind) for v in values)
    return tuple(parse_option(key, p.strip(), kind) for p in text.split(","))


def axis_name(kind: str, field: str) -> str:
    """The rows' ``sweep`` of an option: a field's shortest name (``clusters``, ``support``,
    ``slots``), else the option's."""
    cls = {"graph": GraphConfig, "spec": MethodSpec}.get(kind)
    return _short(cls, field) if cls is not None else field


def make_axis(key: str, text: str, method: str) -> Axis:
    kind, field, typ = axis_kind(key, method)
    return Axis(axis_name(kind, field), kind, field, parse_values(key, text, typ))


def grid_runs(axis: Axis, spec: MethodSpec, config: EvalConfig, out: Path, *,
              data: str | None = None, graph_options: dict | None = None, executor=None,
              ) -> Iterator[tuple[dict, MethodSpec, EvalConfig]]:
    """(the rows' extra fields, spec, config) of each value; graphs are built as they are needed
    (``graph_options``: GraphConfig fields every graph takes; given, a graph is built from
    ``data`` even for an axis of another kind)."""
    graphs = _Graphs(spec, data, dict(graph_options or {}), out, executor)
    if axis.kind not in ("graph", "buffer") and graph_options:
        spec = replace(spec, graph=str(graphs.build("graph", None)))
    for v in axis.values:
        extra = {"sweep": axis.name, "value": v}
        if axis.kind in ("graph", "buffer"):
            yield extra, replace(spec, graph=str(graphs.build(axis.name, v, axis.field))), config
        elif axis.kind == "spec":
            yield extra, replace(spec, **{axis.field: v}), config
        elif axis.kind == "eval":
            yield extra, spec, replace(config, **{axis.field: v})
        elif spec.name == "ha":
            control = dict(spec.options.get("control", {})) | {axis.field: v}
            yield extra, replace(spec, options=spec.options | {"control": control}), config
        else:
            yield extra, replace(spec, options=spec.options | {axis.field: v}), config


class _Graphs:
    """The sweep's graphs, built from one dataset whose entities are read once (per buffer
    size)."""

    def __init__(self, spec: MethodSpec, data: str | None, options: dict, out: Path,
                 executor) -> None:
        self.spec, self.data, self.options, self.out = spec, data, options, Path(out)
        self.executor = executor
        self._chunks = None

    def build(self, name: str, value, field: str | None = None) -> Path:
        from ha_planner.build import build_graph
        from ha_planner.graph_files import save_graph
        from ha_sim_bridge.dataset import OfflineDataset

        from .entity_sources import dataset_chunks, graph_source

        if self.data is None:
            raise UsageError(f"sweeping {name} rebuilds the graph: it needs --data")
        path = self.out / "graphs" / (name if value is None else f"{name}-{value}")
        options = self.options | ({field: value} if field not in (None, "buffer") else {})
        config = GraphConfig.for_env(self.spec.env, **options)
        dataset = OfflineDataset(self.data)
        source = graph_source(dataset, self.spec.entities, self.spec.checkpoint,
                              self.spec.num_slots)
        if field != "buffer" and _same_graph(path, config, source):
            return path  # built by the run that was killed: the same data, the same config
        if field == "buffer" or self._chunks is None:
            chunks = dataset_chunks(dataset, self.spec.entities, self.spec.num_slots,
                                    self.spec.checkpoint, executor=self.executor,
                                    max_episodes=value if field == "buffer" else None)
            if field != "buffer":
                self._chunks = chunks  # the same entities for every graph of the sweep
        save_graph(build_graph(chunks if field == "buffer" else self._chunks, config, source),
                   path)
        return path


def _same_graph(path: Path, config: GraphConfig, source: dict) -> bool:
    """Whether ``path`` holds a graph built with ``config`` on the entities ``source`` names."""
    from ha_planner.graph_files import GraphFileError, load_graph

    if not (path / "graph.json").exists():
        return False
    try:
        meta = load_graph(path).meta
    except (GraphFileError, OSError, ValueError):
        return False
    return meta.build == config and all(getattr(meta, k) == v for k, v in source.items()
                                        if k != "data_meta")
