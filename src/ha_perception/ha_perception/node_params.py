"""The perception node's configuration: one described field per ROS parameter (``ros2 param
describe /perception <name>``). Plain Python: importing this loads neither rclpy nor torch."""
from __future__ import annotations

from dataclasses import dataclass

from ha_msgs_py.envs import DEFAULT_ENV, ENV_NAMES, check_image_size, image_size_of
from ha_msgs_py.fields import check_fields, described, ros_params

__all__ = ["ANY_SIZE", "PerceptionConfig", "PARAMS"]

#: ``image_size`` of a node that takes any square image, resized to the model's input
ANY_SIZE = -1


@dataclass(frozen=True)
class PerceptionConfig:
    """Parameters of the perception node (ROS parameters of the same names)."""

    env: str = described(
        DEFAULT_ENV, "env whose shipped checkpoint to load when `checkpoint` is empty; follows "
                     "the sim bridge's (its episode status)", choices=ENV_NAMES)
    checkpoint: str = described(
        "", "dSLATE checkpoint directory or model.pt; empty: the env's shipped one")
    num_slots: int = described(
        0, "slots K per image; 0: the running task's objects + 1 (the sim bridge's episode "
           "status), the checkpoint's training K before any status", range=(0, 64))
    threads: int = described(1, "torch CPU threads; 0: leave torch's default", range=(0, 256))
    device: str = described(
        "auto", "where dSLATE runs: auto (CUDA when there is one), cpu, cuda or cuda:N")
    compile: bool = described(
        False, "encode through torch.compile (faster once compiled: benchmarks/results/"
               "encode-*.md); each new batch size or K compiles on its first frame (seconds to "
               "tens of seconds, in the worker: that frame waits, the node does not)")
    image_size: int = described(
        0, "side of the square images accepted (the sim bridge's image_size, a multiple of 4); "
           "0: the sim bridge's camera side (its episode status; before one, the env's own: 64, "
           "96 for block-stack); -1: any square image of 16 px or more; resized to the model "
           "input", range=(ANY_SIZE, 4096))
    overlay_period: float = described(
        0.0, "s between slot-mask overlay images (ha/perception/overlay); 0: none",
        range=(0.0, 3600.0))
    annotations: bool = described(
        True, "publish each camera frame's slot centres as an image marker "
              "(ha/perception/annotations), which Foxglove draws over the camera image")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.image_size != ANY_SIZE:
            check_image_size(self.image_size, allow_zero=True)  # the sim bridge's rule (and 0)

    @property
    def image_side(self) -> int | None:
        """The side of the images accepted (the env's own where ``image_size`` is 0); None: any
        square image (``image_size`` -1)."""
        return None if self.image_size == ANY_SIZE else image_size_of(self.env, self.image_size)


PARAMS = ros_params(PerceptionConfig)
