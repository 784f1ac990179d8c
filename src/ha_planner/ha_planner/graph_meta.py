"""What a transition graph records of how it was built: Alg. 1's config and the graph's metadata.

:class:`GraphConfig` is how Alg. 1 runs (Table 6 metrics, Table 7 clusters); :class:`GraphMeta`
is the ``meta`` section of ``graph.json``: the metrics the graph was built with, build
statistics, the build config, and where the entities came from (env, source, dataset, dSLATE
checkpoint). :meth:`GraphMeta.from_json` checks every field's type with a one-line error naming
the file and the field; :meth:`GraphMeta.to_json` writes the section back as it was read.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from ha_msgs_py.envs import env_spec
from ha_msgs_py.errors import UsageError

__all__ = ["TABLE6_METRICS", "GraphConfig", "GraphMeta"]

#: Table 6: (isolate, cluster, bind) metrics per state representation
TABLE6_METRICS = {"attn": ("cosine", "iou", "cosine"),
                  "s": ("cosine", "sqeuclidean", "sqeuclidean")}


@dataclass(frozen=True)
class GraphConfig:
    """How Alg. 1 runs; ``None`` metrics take Table 6's choice for the representation."""

    representation: str = "attn"  # "attn" (block tasks) or "s" (robogym/tabletop), Table 6
    num_clusters: int = 30  # Table 7
    isolate_metric: str | None = None
    cluster_metric: str | None = None
    bind_metric: str | None = None
    max_iter: int = 100  # Lloyd iteration cap
    restarts: int = 3  # k-means++ restarts
    max_fit_points: int | None = 50_000  # distinct states K-means is fitted on (all are bound)
    seed: int = 0
    # a transition whose largest isolate distance is below this moved nothing
    min_change: float = 1e-6
    min_present: float = 0.1  # context slots with less attention mass (tokens) are empty
    # a slot attending to more of the image is background, no object
    background_fraction: float = 0.5
    # fraction of arrivals a context node must be seen in (1: always)
    precondition_support: float = 1.0
    radius_quantile: float = 0.99  # node_radius: this quantile of members' bind distances
    # A context entity occupies its nearest node only within max(scale * node_radius, min_radius)
    # (bind metric units): otherwise the background slot, which is near no node, would "occupy"
    # whichever node ties nearest and show up as a precondition of everything.
    context_radius_scale: float = 2.0
    context_min_radius: float = 0.05
    sample_size: int = 1000  # isolated states kept for the t-SNE figure
    map_ridge: float | None = None  # of the node maps (action_model.py); None: leave-one-out
    point_quantile: float | None = 0.02  # of each node's box of points; None: no boxes

    def __post_init__(self) -> None:
        if self.representation not in TABLE6_METRICS:
            raise UsageError(f"representation must be 'attn' or 's', got {self.representation!r}")
        if not 0.0 < self.precondition_support <= 1.0:
            raise UsageError("precondition_support must be in (0, 1]")
        if self.point_quantile is not None and not 0.0 <= self.point_quantile < 0.5:
            raise UsageError("point_quantile must be in [0, 0.5)")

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
