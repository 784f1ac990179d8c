"""The planner node's configuration: one described field per ROS parameter (``ros2 param describe
/planner <name>``), with their choices from Alg. 2's control config. Plain Python: importing this
loads no rclpy."""
from __future__ import annotations

from dataclasses import dataclass

from ha_msgs_py.envs import DEFAULT_ENV, ENV_NAMES
from ha_msgs_py.fields import check_fields, described, ros_params
from ha_msgs_py.vocabulary import EDGE_ACTIONS, ENTITY_SOURCES, FALLBACKS, PRESETS, SAMPLES

__all__ = ["PlannerConfig", "PARAMS"]


@dataclass(frozen=True)
class PlannerConfig:
    """Parameters of the planner node (ROS parameters of the same names)."""

    env: str = described(DEFAULT_ENV, "env the graph is for; follows the sim bridge's (its "
                                      "episode status)", choices=ENV_NAMES)
    graph: str = described(
        "", "transition graph directory; empty: the shipped data/graphs/<env>-<entities>")
    entities: str = described("dslate", "the source of the slot states the graph was built on",
                              choices=ENTITY_SOURCES)
    mode: str = described(
        "service", "service: answer ha/select_action only; auto: also publish an action per new "
                   "observation", choices=("service", "auto"))
    seed: int = described(0, "seed of Alg. 2's sampling and of the fallback", range=(0, 2**31 - 1))
    max_retries: int = described(
        3, "auto mode: new choices after the sim bridge refuses one, or after actions in a row "
           "that changed nothing", range=(0, 100))
    avoid_no_ops: bool = described(
        True, "auto mode: never send again the action the sim just reported as changing nothing "
              "(choose again, then the random fallback); false: Alg. 2 as published")
    preset: str = described(PRESETS[0], "Alg. 2 as in the paper, or with this project's "
                                        "extensions", choices=PRESETS)
    sample: str = described("", "override the preset's constraint choice; empty: the preset's",
                            choices=("",) + SAMPLES)
    edge_action: str = described("", "override the preset's edge action; empty: the preset's",
                                 choices=("",) + EDGE_ACTIONS)
    fallback: str = described("", "override the preset's fallback; empty: the preset's",
                              choices=("",) + FALLBACKS)

    def __post_init__(self) -> None:
        check_fields(self)


PARAMS = ros_params(PlannerConfig)
