"""One run of the ROS stack (:mod:`.stack`): each field is a flag of ``scripts/run_stack.py``
(and the shared ones of ``ha demo``), derived with :func:`ha_msgs_py.fields.add_flags`.

Plain Python, so that building those parsers imports no rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass

from ha_msgs_py.envs import DEFAULT_ENV, ENV_NAMES
from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import check_fields, described

__all__ = ["StackConfig"]


@dataclass(frozen=True)
class StackConfig:
    """One stack run: which env, how many episodes, which entities, where output goes."""

    env: str = described(DEFAULT_ENV, "env of the sim bridge and the shipped data",
                         choices=ENV_NAMES)
    objects: int = described(5, "objects per task", range=(1, 64))
    setting: str = described("complete", "complete: every object has a goal; partial: a subset",
                             choices=("complete", "partial"))
    episodes: int = described(3, "episodes to run", range=(1, 10**9))
    seed: int = described(
        0, "the first task's seed (later tasks follow from the env's generator)")
    entities: str = described(
        "oracle", "oracle (ground truth from the sim bridge) or dslate (dSLATE perception)",
        choices=("oracle", "dslate"))
    checkpoint: str = described("", "dSLATE checkpoint (default: the shipped one)")
    graph: str = described("", "transition graph directory (default: the shipped one)")
    preset: str = described("paper", "Alg. 2's choices (ha_planner.control.ControlConfig.for_env)",
                            choices=("paper", "extended"))
    image_size: int = described(64, "camera image side (px)")
    horizon_factor: float = described(2.0, "episode horizon as a multiple of the fewest steps")
    num_slots: int = described(0, "K for perception / oracle; 0 = objects + 1")
    in_process: bool = described(False, "all nodes in this process, one executor")
    startup_timeout: float = described(60.0, "s for the nodes to come up")
    episode_timeout: float = described(120.0, "s per episode")
    log_dir: str = described("out/stack", "node logs (separate processes)")
    record: str = described(
        "", "record every ha/ topic into this new rosbag2 bag directory (MCAP); empty: none")
    verbose: bool = described(
        False, "in process: show the nodes' INFO logs (else warnings and errors only)")

    def __post_init__(self) -> None:
        try:
            check_fields(self)
        except UsageError as exc:
            raise UsageError(f"stack: {exc}") from None

    @property
    def slots(self) -> int:
        return self.num_slots or self.objects + 1
