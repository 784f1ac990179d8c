"""The env registry: each of HA's environments once, by name, with its plain per-env constants.

Every package reads env names from here (argparse and ROS choices, tables, ``make_env``'s keys,
the Gymnasium registration in :mod:`ha_sim_bridge.envs`, which owns the env classes). Plain
Python: importing this loads no simulator.

============================= ================================= ===== ========= ==== == =======
CLI name                      Gymnasium id                      image oracle    repr K  objects
============================= ================================= ===== ========= ==== == =======
block-rearrange               HA/BlockRearrange-v0              64    xy        attn 30 1..15
block-stack                   HA/BlockStack-v0                  96    xyz-level attn 47 1..15
tabletop-rearrange            HA/TabletopRearrange-v0           64    xy        s    45 1..40
tabletop-rearrange-continuous HA/TabletopRearrangeContinuous-v0 64    xy        s    45 1..40
============================= ================================= ===== ========= ==== == =======

``tabletop-rearrange`` is the paper's task on robogym's fixed grid, with the paper fork's
demonstration datasets; ``tabletop-rearrange-continuous`` is a harder variant beyond the paper
(continuous positions, random-move datasets, the paper's whole 0.6 x 0.8 table drawn at the image
size) with a perception checkpoint of its own, trained on its data. The block
envs run in PyBullet, the tabletop ones in MuJoCo.

One rule per count, shared by the CLI (through the envs' constructors) and the nodes' parameter
checks: :func:`check_objects` (an env's own object limit: a block task needs a free cell or place
to move through; tabletop places 40 objects at seconds per reset) and :func:`check_image_size`
(a positive multiple of :data:`IMAGE_MULTIPLE`, the token size of dSLATE's and the oracle's grid).
An image size left unset (0 or None, the nodes' and the stack's default) is the env's own:
:func:`image_size_of`.
"""
from __future__ import annotations

import operator
from dataclasses import dataclass

from .errors import UsageError

__all__ = ["EnvSpec", "ENVS", "ENV_NAMES", "DEFAULT_ENV", "HORIZON_FACTOR", "IMAGE_MULTIPLE",
           "NO_EFFECT_STATUSES", "env_spec", "check_objects", "check_image_size", "image_size_of"]


@dataclass(frozen=True)
class EnvSpec:
    """One env's names and constants."""

    name: str  #: CLI name (``--env``, ROS ``env``, results rows, shipped data directories)
    gym_id: str  #: versioned Gymnasium id
    simulator: str  #: PyBullet | MuJoCo
    image_size: int  #: default camera and goal image side, pixels
    oracle_state: str  #: layout of the oracle's state s (ha_sim_bridge.oracle.STATE_LAYOUTS)
    representation: str  #: Table 6: the state representation the graph clusters ("attn" or "s")
    num_clusters: int  #: Table 7: clusters of the graph
    #: Appx. B.3: the paper filters by preconditions (its entities depend on each other)
    preconditions: bool
    #: the most objects a task of this env holds (the fewest is 1)
    max_objects: int
    #: the dataset collector (ha_sim_bridge.dataset): "random" moves or "demonstration"
    collector: str = "random"
    #: the env whose shipped perception checkpoint this env uses (envs that look alike share one)
    checkpoint_env: str = ""
    #: whether the paper reports this task (Tables 1-4); False: a variant beyond the paper
    in_paper: bool = True

    def __post_init__(self) -> None:
        if not self.checkpoint_env:
            object.__setattr__(self, "checkpoint_env", self.name)


ENVS: dict[str, EnvSpec] = {s.name: s for s in (
    EnvSpec("block-rearrange", "HA/BlockRearrange-v0", "PyBullet", image_size=64,
            oracle_state="xy", representation="attn", num_clusters=30, preconditions=False,
            max_objects=15),
    EnvSpec("block-stack", "HA/BlockStack-v0", "PyBullet", image_size=96,
            oracle_state="xyz-level", representation="attn", num_clusters=47, preconditions=True,
            max_objects=15),
    EnvSpec("tabletop-rearrange", "HA/TabletopRearrange-v0", "MuJoCo", image_size=64,
            oracle_state="xy", representation="s", num_clusters=45, preconditions=False,
            max_objects=40, collector="demonstration"),
    EnvSpec("tabletop-rearrange-continuous", "HA/TabletopRearrangeContinuous-v0", "MuJoCo",
            image_size=64, oracle_state="xy", representation="s", num_clusters=45,
            preconditions=False, max_objects=40, in_paper=False),
)}
#: the CLI names, in the order of the tables
ENV_NAMES: tuple[str, ...] = tuple(ENVS)
#: the env of every default (nodes, ``ha rollout``, ``ha demo``)
DEFAULT_ENV = "block-rearrange"
#: an episode's horizon is ceil(HORIZON_FACTOR * the task's fewest steps), the default of every
#: env, node, CLI and results row (Fig. 8 right varies it)
HORIZON_FACTOR = 2.0


def env_spec(name: str) -> EnvSpec:
    """The env of a CLI name (``block-rearrange``) or Gymnasium id (``HA/BlockRearrange-v0``)."""
    for spec in ENVS.values():
        if name in (spec.name, spec.gym_id):
            return spec
    raise UsageError(f"unknown env {name!r}; choose one of {', '.join(ENV_NAMES)}")


#: the action statuses (``info["action_status"]``, of ``ha_sim_bridge.envs.task.ACTION_STATUSES``)
#: of an executed action that changed nothing: the planner node does not send it again
NO_EFFECT_STATUSES = ("missed", "out_of_workspace", "occupied", "unchanged")

#: image sides are multiples of this (the token grid is image / 4, for dSLATE and the oracle)
IMAGE_MULTIPLE = 4


def _integer(value) -> int | None:
    if isinstance(value, bool):
        return None
    try:
        return operator.index(value)
    except TypeError:
        return None


def check_objects(env: str, objects, name: str = "objects") -> int:
    """``objects`` if the env ``env`` holds that many objects, else a one-line UsageError."""
    spec, n = env_spec(env), _integer(objects)
    if n is None or not 1 <= n <= spec.max_objects:
        raise UsageError(f"{name}: {spec.name} holds 1..{spec.max_objects} objects, got "
                         f"{objects!r}")
    return n


def check_image_size(side, name: str = "image_size", allow_zero: bool = False) -> int:
    """``side`` if it is a positive multiple of :data:`IMAGE_MULTIPLE` (or 0 with
    ``allow_zero``), else a one-line UsageError."""
    n = _integer(side)
    if n is None or not ((n > 0 and n % IMAGE_MULTIPLE == 0) or (allow_zero and n == 0)):
        zero = " (or 0)" if allow_zero else ""
        raise UsageError(f"{name} must be a positive multiple of {IMAGE_MULTIPLE}{zero}, got "
                         f"{side!r}")
    return n


def image_size_of(env: str, side: int | None = None) -> int:
    """The camera image side of ``env``: ``side`` where set, else (0 or None) the env's own."""
    return int(side) if side else env_spec(env).image_size
