"""The planner node's ROS parameters (``ros2 param describe /planner <name>``), with their choices from
Alg. 2's control config. Plain Python: importing this loads no rclpy."""
from __future__ import annotations

from ha_msgs_py.params import Param

from .control import EDGE_ACTIONS, FALLBACKS, SAMPLES

__all__ = ["PARAMS"]

PARAMS = {
    "env": Param("block-rearrange", "env the graph is for", choices=("block-rearrange", "block-stack",
                                                                     "tabletop-rearrange")),
    "graph": Param("", "transition graph directory; empty: the shipped data/graphs/<env>-<entities>"),
    "entities": Param("dslate", "the source of the slot states the graph was built on", choices=("dslate", "oracle")),
    "mode": Param("service", "service: answer ha/select_action only; auto: also publish an action per new "
                             "observation", choices=("service", "auto")),
    "seed": Param(0, "seed of Alg. 2's sampling and of the fallback", range=(0, 2**31 - 1)),
    "max_retries": Param(3, "auto mode: new choices after the sim bridge refuses one", range=(0, 100)),
    "preset": Param("paper", "Alg. 2 as in the paper, or with this project's extensions",
                    choices=("paper", "extended")),
    "sample": Param("", "override the preset's constraint choice; empty: the preset's", choices=("",) + SAMPLES),
    "edge_action": Param("", "override the preset's edge action; empty: the preset's",
                         choices=("",) + EDGE_ACTIONS),
    "fallback": Param("", "override the preset's fallback; empty: the preset's", choices=("",) + FALLBACKS),
}
