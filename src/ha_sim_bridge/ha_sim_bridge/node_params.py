"""The sim bridge node's configuration: one described field per ROS parameter (``ros2 param
describe /sim_bridge <name>``), checked against the env's own limits. Plain Python: importing this
loads neither rclpy nor a simulator."""
from __future__ import annotations

import math
from dataclasses import dataclass

from ha_msgs_py.envs import (
    DEFAULT_ENV,
    ENV_NAMES,
    HORIZON_FACTOR,
    check_image_size,
    check_objects,
    env_spec,
    image_size_of,
)
from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import check_fields, described, ros_params
from ha_msgs_py.vocabulary import ENTITY_SOURCES, SETTINGS

__all__ = ["SimBridgeConfig", "PARAMS"]


@dataclass(frozen=True)
class SimBridgeConfig:
    """Parameters of the sim bridge (the ROS parameters of the same names derive from them)."""

    env: str = described(DEFAULT_ENV, "the env to simulate", choices=ENV_NAMES)
    objects: int = described(
        4, "objects in the scene, 1 up to the env's own limit (block-*: 15, tabletop: 40)",
        range=(1, 64))
    setting: str = described(
        SETTINGS[0], "complete: every object constrained; partial: a random subset",
        choices=SETTINGS)
    seed: int = described(0, "seed of the session's first task and of the first in each new "
                          "world (later tasks follow from it)",
                          range=(0, 2**31 - 1))
    image_size: int = described(
        0, "camera and goal image side in pixels (a multiple of 4); 0: the env's own (64, 96 for "
           "block-stack); goal images of another size are refused", range=(0, 4096))
    horizon_factor: float = described(
        HORIZON_FACTOR, "episode horizon = ceil(horizon_factor * fewest steps)",
        range=(0.01, 1000.0))
    entities: str = described(
        "dslate", "who makes the slot states: oracle (ground truth from the sim bridge) or dslate "
                  "(the perception node)", choices=ENTITY_SOURCES)
    num_slots: int = described(0, "oracle slots K; 0: objects + 1", range=(0, 128))
    republish_period: float = described(
        1.0, "seconds between re-publications of the newest camera image (same stamp); 0: never",
        range=(0.0, 3600.0))
    autostart: bool = described(
        True, "start the first task at start-up (else wait for the reset service)")

    def __post_init__(self) -> None:
        check_fields(self)  # each value inside its declared choices and range
        # the env's own limits, one rule each, shared with the CLI (ha_msgs_py.envs)
        check_objects(self.env, self.objects)
        check_image_size(self.image_size, allow_zero=True)
        if not (self.horizon_factor > 0 and math.isfinite(self.horizon_factor)):
            raise UsageError(f"horizon_factor must be > 0, got {self.horizon_factor}")
        if self.num_slots and self.num_slots < self.objects + 1:
            raise UsageError(f"{self.objects} objects need num_slots >= {self.objects + 1} (one "
                             f"per object and the background), got {self.num_slots}")
        if not self.republish_period >= 0:  # NaN too
            raise UsageError(f"republish_period must be >= 0, got {self.republish_period}")

    @property
    def slots(self) -> int:
        return self.num_slots or self.objects + 1

    @property
    def image_side(self) -> int:
        """The camera and goal image side: ``image_size``, or the env's own where it is 0."""
        return image_size_of(self.env, self.image_size)

    def world(self) -> tuple:
        """The fields that need a new env when they change."""
        return (env_spec(self.env).gym_id, self.objects, self.setting, self.image_side,
                self.horizon_factor)


PARAMS = ros_params(SimBridgeConfig)
