"""One run of the ROS stack (:mod:`.stack`): the configs of its three nodes, composed, and how the
run goes.

A :class:`StackConfig` holds a :class:`~ha_sim_bridge.node_params.SimBridgeConfig`, a
:class:`~ha_perception.node_params.PerceptionConfig` and a
:class:`~ha_planner.node_params.PlannerConfig`: the nodes' settings are those configs' fields,
with their checks, and nothing here types them again. The flags of ``scripts/run_stack.py`` (and
the shared ones of ``ha demo``) derive from those fields (:data:`NODE_FLAGS`) and from the run's
own fields, with :func:`ha_msgs_py.fields.add_flags`; :meth:`StackConfig.of` builds a config from
the same flat names.

Plain Python, so that building those parsers imports no rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import add_flags, check_fields, described, flag_values
from ha_perception.node_params import PerceptionConfig
from ha_planner.node_params import PlannerConfig
from ha_sim_bridge.node_params import SimBridgeConfig

__all__ = ["NODE_FLAGS", "PARTS", "RECORDED_OVERLAY_PERIOD", "StackConfig", "add_stack_flags",
           "stack_flag_values"]

#: the config class of each node of a stack, by node name
_CLASSES = {"sim_bridge": SimBridgeConfig, "perception": PerceptionConfig,
            "planner": PlannerConfig}
PARTS = tuple(_CLASSES)
#: the node settings a stack run takes as flags: each is the field of that name of the first node
#: named (its help, type, choices and range) and sets that field in every node named
NODE_FLAGS: dict[str, tuple[str, ...]] = {
    "env": ("sim_bridge", "perception", "planner"),
    "objects": ("sim_bridge",),
    "setting": ("sim_bridge",),
    "seed": ("sim_bridge", "planner"),
    "entities": ("sim_bridge", "planner"),
    "checkpoint": ("perception",),
    "graph": ("planner",),
    "preset": ("planner",),
    "image_size": ("sim_bridge", "perception"),
    "horizon_factor": ("sim_bridge",),
    "num_slots": ("sim_bridge",),
}
#: s between slot overlays in a recorded run: the rate docs/ROS.md's viewers section turns it on
#: with, and the ``viz`` variant of benchmarks/bench_stack.py measures
RECORDED_OVERLAY_PERIOD = 0.5


@dataclass(frozen=True)
class StackConfig:
    """One stack run: the three nodes' configs, how many episodes, where output goes.

    The stack's defaults differ from the nodes' own in two settings: 5 objects and oracle
    entities. As the stack runs them (:meth:`node_configs`), the sim bridge waits for the
    runner's resets, the planner acts by itself (``mode`` auto) and perception encodes
    ``slots`` slots, the sim bridge's K (``num_slots``, 0: objects + 1). A recorded run draws
    the slot overlay every :data:`RECORDED_OVERLAY_PERIOD` s unless perception's
    ``overlay_period`` says otherwise, so that the bag shows what the viewers' layouts show.
    """

    sim_bridge: SimBridgeConfig = field(
        default_factory=lambda: SimBridgeConfig(objects=5, entities="oracle"))
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    planner: PlannerConfig = field(default_factory=lambda: PlannerConfig(entities="oracle"))
    episodes: int = described(3, "episodes to run", range=(1, 10**9))
    in_process: bool = described(False, "all nodes in this process, one executor")
    startup_timeout: float = described(60.0, "s for the nodes to come up (> 0)",
                                       range=(0.0, 86400.0))
    episode_timeout: float = described(120.0, "s per episode (> 0)", range=(0.0, 86400.0))
    log_dir: str = described("out/stack", "node logs (separate processes)")
    record: str = described(
        "", "record every topic of the stack (ha/ and diagnostics) into this new rosbag2 bag "
            "directory (MCAP); empty: none")
    verbose: bool = described(
        False, "in process: show the nodes' INFO logs (else warnings and errors only)")

    def __post_init__(self) -> None:
        try:
            check_fields(self)
            for name in ("startup_timeout", "episode_timeout"):
                if not getattr(self, name) > 0:
                    raise UsageError(f"{name} must be > 0, got {getattr(self, name)}")
            for name, parts in NODE_FLAGS.items():
                values = {part: getattr(getattr(self, part), name) for part in parts}
                if len(set(values.values())) > 1:
                    raise UsageError(f"the nodes' {name} differ: {values}")
        except UsageError as exc:
            raise UsageError(f"stack: {exc}") from None

    @classmethod
    def of(cls, **values) -> StackConfig:
        """A stack from flat values by flag name: each of :data:`NODE_FLAGS` sets its nodes'
        fields, the others are the run's fields; what is not given is the default's."""
        default = cls()
        parts = {}
        try:
            for part in PARTS:
                mine = {k: v for k, v in values.items() if part in NODE_FLAGS.get(k, ())}
                parts[part] = replace(getattr(default, part), **mine)
        except UsageError as exc:
            raise UsageError(f"stack: {exc}") from None
        return cls(**parts, **{k: v for k, v in values.items() if k not in NODE_FLAGS})

    #: the run's env, object count, entity source and slots K (the sim bridge's, shared by all)
    env = property(lambda self: self.sim_bridge.env)
    objects = property(lambda self: self.sim_bridge.objects)
    entities = property(lambda self: self.sim_bridge.entities)
    slots = property(lambda self: self.sim_bridge.slots)

    def node_configs(self) -> dict[str, object]:
        """Each node's config as the stack runs it (class doc); perception only with dslate
        entities."""
        oracle = self.entities == "oracle"
        out = {"sim_bridge": replace(self.sim_bridge, autostart=False,
                                     num_slots=self.slots if oracle else 0),
               "planner": replace(self.planner, mode="auto")}
        if not oracle:
            overlay = self.perception.overlay_period or (
                RECORDED_OVERLAY_PERIOD if self.record else 0.0)
            out["perception"] = replace(self.perception, num_slots=self.slots,
                                        overlay_period=overlay)
        return out


def add_stack_flags(parser, only: tuple[str, ...] | None = None) -> None:
    """The flags of a stack run (``only`` those, where given), each defaulting to
    ``StackConfig()``'s value: :data:`NODE_FLAGS` from their nodes' fields, then the run's."""
    default = StackConfig()
    for name, (part, *_) in NODE_FLAGS.items():
        if only is None or name in only:
            add_flags(parser, _CLASSES[part], only=(name,), defaults=getattr(default, part))
    add_flags(parser, StackConfig, defaults=True, skip=PARTS, only=only)


def stack_flag_values(args, only: tuple[str, ...] | None = None) -> dict:
    """The flags of :func:`add_stack_flags` as keyword arguments of :meth:`StackConfig.of`."""
    out = {}
    for name, (part, *_) in NODE_FLAGS.items():
        if only is None or name in only:
            out |= flag_values(args, _CLASSES[part], only=(name,))
    return out | flag_values(args, StackConfig, skip=PARTS, only=only)
