"""What a transition graph records of how it was built: Alg. 1's config and the graph's metadata.

:class:`GraphConfig` is how Alg. 1 runs (Table 6 metrics, Table 7 clusters); :class:`GraphMeta`
is the ``meta`` section of ``graph.json``: the metrics the graph was built with, build
statistics, the build config, and where the entities came from (env, source, dataset, dSLATE
checkpoint). :meth:`GraphMeta.from_json` checks every field's type with a one-line error naming
the file and the field; :meth:`GraphMeta.to_json` writes the section back as it was read.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from math import inf

from ha_msgs_py.envs import env_spec
from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import check_fields, described

from .kmeans import METRICS

__all__ = ["TABLE6_METRICS", "GraphConfig", "GraphMeta"]

#: Table 6: (isolate, cluster, bind) metrics per state representation
TABLE6_METRICS = {"attn": ("cosine", "iou", "cosine"),
                  "s": ("cosine", "sqeuclidean", "sqeuclidean")}


_REPS, _METRIC = tuple(TABLE6_METRICS), "metric (default: Table 6's)"
_COUNT, _POSITIVE, _SHARE = (1, inf), (0.0, inf), (0.0, 1.0)  # declared ranges (inclusive)


@dataclass(frozen=True)
class GraphConfig:
    """How Alg. 1 runs; ``None`` metrics take Table 6's choice for the representation. Each field
    is a flag of ``ha graph build`` (``ha_msgs_py.fields``)."""

    representation: str = described("attn", "state the nodes cluster (Table 6): attn (block "
                                     "tasks) or s (tabletop); default: the env's", choices=_REPS)
    num_clusters: int = described(30, "K-means clusters (Table 7; default: the env's)",
                                  range=_COUNT, aliases=("--clusters",))
    isolate_metric: str | None = described(None, "isolate " + _METRIC, choices=METRICS)
    cluster_metric: str | None = described(None, "cluster " + _METRIC, choices=METRICS)
    bind_metric: str | None = described(None, "bind " + _METRIC, choices=METRICS)
    max_iter: int = described(100, "Lloyd iteration cap", range=_COUNT)
    restarts: int = described(3, "k-means++ restarts", range=_COUNT)
    max_fit_points: int | None = described(
        50_000, "distinct states K-means is fitted on (all are bound)", range=_COUNT)
    seed: int = described(0, "seed of K-means and of the t-SNE sample", range=(0, inf))
    min_change: float = described(1e-6, "a transition whose largest isolate distance is below "
                                        "this moved nothing", range=_POSITIVE)
    min_present: float = described(0.1, "context slots with less attention mass (tokens) are "
                                        "empty", range=_POSITIVE)
    background_fraction: float = described(0.5, "a slot attending to more of the image than "
                                                "this is background, no object", range=_SHARE)
    precondition_support: float = described(1.0, "fraction of arrivals a context node must be "
                                                 "seen in, in (0, 1]", range=_SHARE,
                                            aliases=("--support",))
    radius_quantile: float = described(0.99, "node radius: this quantile of its members' bind "
                                             "distances", range=_SHARE)
    # A context entity occupies its nearest node only within max(scale * node_radius, min_radius)
    # (bind metric units): otherwise the background slot, which is near no node, would "occupy"
    # whichever node ties nearest and show up as a precondition of everything.
    context_radius_scale: float = described(2.0, "a context entity occupies its nearest node "
                                                 "within this x the node's radius ...",
                                            range=_POSITIVE)
    context_min_radius: float = described(0.05, "... or within this bind distance",
                                          range=_POSITIVE)
    sample_size: int = described(1000, "isolated states kept for the t-SNE figure", range=(0, inf))
    map_ridge: float | None = described(
        None, "ridge of the per-node state -> pick/place maps, relative to tr(Xc^T Xc) / D "
              "(default: chosen per node by leave-one-out error)", range=_POSITIVE)
    point_quantile: float | None = described(
        0.02, "the maps' points stay inside this and 1 - this quantile (per axis) of each node's "
              "points, in [0, 0.5); None: no boxes", range=(0.0, 0.5))

    def __post_init__(self) -> None:
        # the messages of the rules with an open end (a declared range is closed)
        if self.representation not in TABLE6_METRICS:
            raise UsageError(f"representation must be 'attn' or 's', got {self.representation!r}")
        if not 0.0 < self.precondition_support <= 1.0:
            raise UsageError("precondition_support must be in (0, 1]")
        if self.point_quantile is not None and not 0.0 <= self.point_quantile < 0.5:
            raise UsageError("point_quantile must be in [0, 0.5)")
        check_fields(self)

    @classmethod
    def for_env(cls, env: str, **overrides) -> "GraphConfig":
        """Table 6/7 defaults for an env name (the registry's, ha_msgs_py.envs), with ``overrides``
        (None values are ignored)."""
        spec = env_spec(env)
        kw = {"representation": spec.representation, "num_clusters": spec.num_clusters}
        kw |= {k: v for k, v in overrides.items() if v is not None}
        return cls(**kw)

    @property
    def metrics(self) -> tuple[str, str, str]:
        """(isolate, cluster, bind) metrics after Table 6 defaults."""
        iso, clu, bnd = TABLE6_METRICS[self.representation]
        return (self.isolate_metric or iso, self.cluster_metric or clu, self.bind_metric or bnd)


_INT, _FLOAT, _STR, _DICT = "an integer", "a number", "a string", "a JSON object"
#: GraphConfig fields added after graphs were shipped: absent from an older config, they read as
#: None (what the older build did) and are written absent again
_LATER_CONFIG = ("point_quantile",)
_WIDTH_KEYS = ("z", "s", "attn")
_REQUIRED = ("representation", "isolate_metric", "cluster_metric", "bind_metric")


@dataclass(frozen=True)
class GraphMeta:
    """The ``meta`` section of ``graph.json`` (module doc); ``None`` where a graph records nothing.

    ``unset`` names the optional fields that the section did not hold at all (graphs built by
    older code, or with less provenance): while still None they are written absent again, so a
    loaded graph saves the same ``graph.json``.
    """

    representation: str  # "attn" or "s": which entity field the nodes cluster (Table 6)
    isolate_metric: str
    cluster_metric: str
    bind_metric: str
    num_clusters: int | None = None  # K-means' k (Table 7); num_nodes may be fewer
    num_nodes: int | None = None
    transitions: int | None = None  # in the buffer
    transitions_used: int | None = None  # that changed some entity (the edges' transitions)
    transitions_unchanged: int | None = None
    isolate_accuracy: float | None = None  # against the moved object, oracle slots only
    distinct_states: int | None = None
    kmeans_inertia: float | None = None
    kmeans_iterations: int | None = None
    build_seconds: float | None = None
    config: GraphConfig | None = None  # how Alg. 1 ran
    entity_widths: dict[str, int] | None = None  # {"z": Dz, "s": Ds, "attn": N} it was built on
    env: str | None = None
    entities: str | None = None  # "oracle" or "dslate"
    data: str | None = None  # the offline dataset's directory
    data_meta: dict | None = None  # that dataset's meta.json (workspace, image size, ...)
    checkpoint: str | None = None  # the dSLATE checkpoint given at build (None: the shipped one)
    num_slots: int | None = None  # K given at build (None: the default)
    checkpoint_sha: str | None = None  # short SHA-256 of the dSLATE weights the entities came from
    unset: frozenset[str] = field(default=frozenset(), compare=False)

    def __post_init__(self) -> None:
        if self.representation not in TABLE6_METRICS:
            raise UsageError(f"unknown state representation {self.representation!r}")

    @property
    def build(self) -> GraphConfig:
        """The build config; GraphConfig's defaults for a graph that records none."""
        if self.config is not None:
            return self.config
        return GraphConfig(representation=self.representation)

    @classmethod
    def from_json(cls, body: dict, source: str = "graph metadata",
                  error: type[Exception] = UsageError) -> GraphMeta:
        """Parse a ``meta`` section; ``error(one line naming source and field)`` if malformed."""
        if not isinstance(body, dict):
            raise error(f"{source}: meta is not {_DICT}")
        known = {f.name: f for f in fields(cls) if f.name != "unset"}
        extra = sorted(set(body) - set(known))
        if extra:
            raise error(f"{source}: meta has unknown field {extra[0]!r}")
        values = {}
        for name in known:
            if name not in body:
                if name in _REQUIRED:
                    raise error(f"{source}: meta lacks the field {name!r}")
                continue
            values[name] = _parse(name, body[name], source, error)
        try:
            return cls(**values, unset=frozenset(set(known) - set(body)))
        except UsageError as exc:
            raise error(f"{source}: meta field 'representation': {exc}") from None

    def to_json(self) -> dict:
        """The ``meta`` section: every field but the ``unset`` ones still None; config a dict."""
        absent = {name for name in self.unset if getattr(self, name) is None}
        names = [f.name for f in fields(self) if f.name != "unset" and f.name not in absent]
        out = {name: getattr(self, name) for name in names}
        if out.get("config") is not None:
            out["config"] = {k: v for k, v in asdict(self.config).items()
                             if not (k in _LATER_CONFIG and v is None)}
        return out


#: each field's JSON kind, read from its annotation ("int | None" -> an integer, ...)
_KINDS = {f.name: {"int": _INT, "float": _FLOAT, "str": _STR}.get(f.type.split()[0], _DICT)
          for f in fields(GraphMeta)}


def _parse(name: str, value, source: str, error: type[Exception]):
    """One meta field, type-checked: ``None`` for an optional field, else its kind."""
    kind = _KINDS[name]
    if value is None and name not in _REQUIRED:
        return None
    ok = {_INT: isinstance(value, int) and not isinstance(value, bool),
          _FLOAT: isinstance(value, (int, float)) and not isinstance(value, bool),
          _STR: isinstance(value, str), _DICT: isinstance(value, dict)}[kind]
    if not ok:
        raise error(f"{source}: meta field {name!r} must be {kind}, got {value!r}")
    if name == "config":
        try:
            return GraphConfig(**({k: None for k in _LATER_CONFIG} | value))
        except (TypeError, UsageError) as exc:
            raise error(f"{source}: meta field 'config' is not a GraphConfig: {exc}") from None
    if name == "entity_widths":
        if sorted(value) != sorted(_WIDTH_KEYS) or not all(type(v) is int for v in value.values()):
            raise error(f"{source}: meta field 'entity_widths' must map z, s and attn to "
                        f"integers, got {value!r}")
        return dict(value)
    return value
