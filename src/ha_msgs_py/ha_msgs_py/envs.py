"""The env registry: each of HA's environments once, by name, with its plain per-env constants.

Every package reads env names from here (argparse and ROS choices, tables, ``make_env``'s keys,
the Gymnasium registration in :mod:`ha_sim_bridge.envs`, which owns the env classes). Plain
Python: importing this loads no simulator.

============================= ================================= ======== ===== ========= ==== ==
CLI name                      Gymnasium id                      sim      image oracle    repr K
============================= ================================= ======== ===== ========= ==== ==
block-rearrange               HA/BlockRearrange-v0              PyBullet 64    xy        attn 30
block-stack                   HA/BlockStack-v0                  PyBullet 96    xyz-level attn 47
tabletop-rearrange            HA/TabletopRearrange-v0           MuJoCo   64    xy        s    45
tabletop-rearrange-continuous HA/TabletopRearrangeContinuous-v0 MuJoCo   64    xy        s    45
============================= ================================= ======== ===== ========= ==== ==

``tabletop-rearrange`` is the paper's task on robogym's fixed grid, with the paper fork's
demonstration datasets; ``tabletop-rearrange-continuous`` is a harder variant beyond the paper
(continuous positions, random-move datasets) that shares its perception checkpoint.
"""
from __future__ import annotations

from dataclasses import dataclass

from .errors import UsageError

__all__ = ["EnvSpec", "ENVS", "ENV_NAMES", "DEFAULT_ENV", "env_spec"]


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
            oracle_state="xy", representation="attn", num_clusters=30, preconditions=False),
    EnvSpec("block-stack", "HA/BlockStack-v0", "PyBullet", image_size=96,
            oracle_state="xyz-level", representation="attn", num_clusters=47, preconditions=True),
    EnvSpec("tabletop-rearrange", "HA/TabletopRearrange-v0", "MuJoCo", image_size=64,
            oracle_state="xy", representation="s", num_clusters=45, preconditions=False,
            collector="demonstration"),
    EnvSpec("tabletop-rearrange-continuous", "HA/TabletopRearrangeContinuous-v0", "MuJoCo",
            image_size=64, oracle_state="xy", representation="s", num_clusters=45,
            preconditions=False, checkpoint_env="tabletop-rearrange", in_paper=False),
)}
#: the CLI names, in the order of the tables
ENV_NAMES: tuple[str, ...] = tuple(ENVS)
#: the env of every default (nodes, ``ha rollout``, ``ha demo``)
DEFAULT_ENV = "block-rearrange"


def env_spec(name: str) -> EnvSpec:
    """The env of a CLI name (``block-rearrange``) or Gymnasium id (``HA/BlockRearrange-v0``)."""
    for spec in ENVS.values():
        if name in (spec.name, spec.gym_id):
            return spec
    raise UsageError(f"unknown env {name!r}; choose one of {', '.join(ENV_NAMES)}")
