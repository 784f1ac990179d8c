"""``perception`` node: camera and goal images -> slot states h = (z, s, attn) with dSLATE (Alg. 2
l.4).

Subscribes the camera image (best effort) and the goal image (latched); publishes current and goal
slot states (latched PointCloud2, see ha_msgs_py.codecs), each stamped like its image.

Under an image flood it keeps latency bounded: the subscription callbacks only drop the message
into a depth-1 mailbox per stream (a newer frame replaces an unprocessed one, which counts as
dropped), and one worker thread encodes whatever is newest, the goal and the camera frame
together in one batch when both wait. A frame with the stamp of the last one encoded (a
re-publication of the same observation) is skipped; any other stamp is encoded, so a frame
stamped in the future cannot silence the ones after it. The hand-off and the stamp rule are
:class:`ha_perception.mailbox.Mailbox` (``self.mailbox``), without ROS.

Image sizes: only square images of ``image_size`` (the default 0: the sim bridge's camera side,
which its episode status says; the env's own before any status) are encoded, the same rule the
sim bridge applies to goal images, so a goal the sim refuses never replaces the goal slot
states. With ``image_size:=-1`` any square image of 16 px
or more is accepted and resized to the model's input (each new size is logged once). Others are
refused; each distinct reason is logged once. The camera topic is best effort: a frame too large
for the transport (megabytes) may never arrive, and nothing can log that here.

Parameters (``ros2 param describe /perception <name>``): ``checkpoint`` (path; empty = the shipped
one, ``ha_perception.api.default_checkpoint(env)``), ``env`` (the sim bridge's: a status of
another env sets it, which loads that env's shipped checkpoint; with a checkpoint of another env
set, perception says in one line that it cannot follow and encodes none of that env's frames),
``num_slots`` (0: the running task's objects + 1, from the sim bridge's episode status; the
checkpoint's training K until a status says; a K that cannot hold the running task is refused,
one that cannot hold a later task is one warning per task), ``threads`` (torch CPU
threads), ``device``, ``compile`` (encode
through ``torch.compile``; each new batch size or K compiles on its first frame, in the worker,
and the probe that proves a change runs eagerly, so no parameter call waits for a compiler; the
compiled path first runs on a frame, falling back to the eager one if the compiler fails),
``image_size`` and ``overlay_period`` (s between slot-mask overlay images on
``ha/perception/overlay``, each slot its colour and index; 0, the default, publishes none and
costs nothing) and ``annotations`` (each camera frame's slot centres as an image marker on
``ha/perception/annotations``, stamped like the frame; on by default). A missing or corrupt
checkpoint is logged and leaves the node up without a model (images are dropped with a throttled
error); setting ``checkpoint`` to a good file then loads it. Every change is proved before it is
accepted (a new checkpoint loads with finite weights and encodes a probe frame to finite slot
states; ``image_size`` is -1 or a multiple of 4 or 0 (the sim bridge's rule), accepting the newest
camera frame; a new ``num_slots`` encodes and holds the running task; ``env`` is the sim
bridge's); refused, the old configuration runs on and the reason
is the result's one line; accepted, the newest goal and camera frames are encoded again. On every
load the node latches what makes its slot states (``EntitiesInfo``: source, checkpoint hash,
widths) on the entities-info topic. ``entities:=oracle`` stacks do not start this node at all: the
sim bridge publishes ground truth on the same topics.
"""
from __future__ import annotations

import sys
import threading
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import ImageMarker

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import (
    entities_to_msg,
    image_to_msg,
    msg_to_image,
    msg_to_status,
    slots_to_image_marker,
    stamp_ns,
)
from ha_msgs_py.entities_info import EntitiesInfo, entities_info_to_msg
from ha_msgs_py.envs import ENVS
from ha_msgs_py.errors import CodecError, UsageError
from ha_msgs_py.node_main import destroyed_if_init_fails, run_node
from ha_msgs_py.params import declare_all, on_set_parameters

from .mailbox import Mailbox
from .node_params import PARAMS, PerceptionConfig
from .overlay import slot_centres, slot_overlay

__all__ = ["PerceptionNode", "main"]


@destroyed_if_init_fails
class PerceptionNode(Node):
    """dSLATE as a ROS node (module docstring). ``**kwargs`` go to Node (e.g. ``context=``)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("perception", **kwargs)
        declare_all(self, PARAMS)
        #: the configuration in force (the parameters, once a change has been proved and accepted)
        self.config = PerceptionConfig(**{name: self.get_parameter(name).value
                                          for name in PARAMS})
        self._model = None
        self._logged: set[str] = set()  # reasons already logged (each refusal is logged once)
        self.mailbox = Mailbox()  #: newest frame and goal per stream, for the worker
        self.latency_ms: deque[float] = deque(maxlen=2000)  #: receive -> publish, per image
        self.slot_publishers = {
            "goal": self.create_publisher(PointCloud2, topics.GOAL_ENTITIES, qos.LATCHED),
            "camera": self.create_publisher(PointCloud2, topics.CURRENT_ENTITIES, qos.LATCHED)}
        self.info_publisher = self.create_publisher(String, topics.ENTITIES_INFO, qos.LATCHED)
        self.overlay_publisher = self.create_publisher(Image, topics.SLOT_OVERLAY, qos.LATCHED)
        self.annotation_publisher = self.create_publisher(ImageMarker, topics.SLOT_ANNOTATIONS,
                                                          qos.LATCHED)
        self._overlay_at = -float("inf")  # monotonic time of the last overlay
        # the sim bridge's task (its episode status): objects, image side, env
        self._task_objects: int | None = None
        self._task_side: int | None = None
        self._sim_env: str | None = None
        self._serving = True  # whether this node can encode the sim bridge's task (its env)
        self._warned_episode = -1  # the last task told that num_slots cannot hold it
        try:
            self._install(*self._load({}))
        except (OSError, ValueError, RuntimeError) as exc:
            self.get_logger().error(f"no perception model: {exc}; set the `checkpoint` parameter "
                                    f"to a good file")
        # subscribe after loading, so that a matched subscription means a model is ready; the
        # status first: an executor runs ready callbacks in that order, and a status can change
        # what the next frames need (the env, K, the image size)
        self.create_subscription(DiagnosticArray, topics.EPISODE_STATUS, self.on_status,
                                 qos.LATCHED)
        self.create_subscription(Image, topics.CAMERA_IMAGE, lambda m: self.on_image("camera", m),
                                 qos.CAMERA)
        # a goal published volatile (``ros2 topic pub``'s default) cannot match this latched
        # subscription; the sim bridge adopts it and re-publishes it latched, so that is no fault
        self.create_subscription(
            Image, topics.GOAL_IMAGE, lambda m: self.on_image("goal", m), qos.LATCHED,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=self._on_goal_publisher))
        on_set_parameters(self, PARAMS, self._apply_parameters, refused=(UsageError,))
        self.worker = threading.Thread(target=self._work, name="perception-worker", daemon=True)
        self.worker.start()

    @property
    def model(self):
        """The loaded ``ha_perception.api.Perception`` (None: no model)."""
        return self._model

    @property
    def model_loaded(self) -> bool:
        return self._model is not None

    @property
    def num_slots(self) -> int | None:
        """K of the next encode: the ``num_slots`` parameter where set, else the running task's
        objects + 1 (the sim bridge's episode status), else (None) the checkpoint's training K."""
        if self.config.num_slots:
            return self.config.num_slots
        return None if self._task_objects is None else self._task_objects + 1

    @property
    def dropped(self) -> int:
        """Frames replaced before they were encoded."""
        return self.mailbox.dropped

    # ---- model and parameters ------------------------------------------------------------------
    def _load(self, values: dict):
        from .api import Perception, default_checkpoint  # torch loads with the model, not the node

        p = self._config_values() | values
        path = p["checkpoint"] or str(default_checkpoint(p["env"]))
        threads = int(p["threads"])
        if threads > 0:
            import torch

            torch.set_num_threads(threads)
        model = Perception.from_checkpoint(path, p["device"], compile=bool(p["compile"]))
        return model, path

    def _install(self, model, path) -> None:
        """Swap in a loaded model, announce it, and encode the latched goal again with it (the
        goal image is not sent again, and its old slot states came from the previous model)."""
        self._model = model
        self.mailbox.restart()  # the newest goal and frame again, with this model
        m = model.model.cfg
        self.info_publisher.publish(entities_info_to_msg(EntitiesInfo(
            "dslate", model.z_dim, m.slots.s_dim, m.num_tokens, model.fingerprint, str(path))))
        self.get_logger().info(f"perception model loaded from {path} (weights "
                               f"{model.fingerprint})")

    def _apply_parameters(self, values: dict) -> None:
        """Build the new configuration and prove it before taking it (issue #28): values inside
        their rules, a new model loaded and probed (finite slot states), the newest camera frame
        accepted by the new image size, and the model encodes with the new K. A UsageError
        refuses it (``ha_msgs_py.params.on_set_parameters``): the old configuration keeps running.
        Taken: the newest goal and camera frames are encoded again with it."""
        new = PerceptionConfig(**(self._config_values() | values))
        self._check_task(values, new)
        model, path = self._model, None
        if {"checkpoint", "env", "threads", "device", "compile"} & set(values):
            try:
                model, path = self._load(values)
            except (OSError, ValueError, RuntimeError) as exc:
                raise UsageError(f"cannot load checkpoint: {exc}") from None
        newest = self.mailbox.newest("camera")
        if newest is not None and "image_size" in values:
            try:
                self._decode("camera", newest, new, log=False)
            except CodecError as exc:
                raise UsageError(f"image_size {new.image_size} refused: the newest camera "
                                 f"frame does not fit it ({exc}); set the sim bridge's "
                                 f"image_size first") from None
        if model is not None and "num_slots" in values:
            try:
                model.probe(new.num_slots or None)
            except (ValueError, RuntimeError) as exc:
                raise UsageError(f"num_slots {new.num_slots} refused: {exc}") from None
        self.config = new
        if path is not None:
            self._install(model, path)  # announces it and encodes the newest frames again
        else:
            self.mailbox.restart()  # the newest goal and frame again, with the new values

    def _check_task(self, values: dict, new: PerceptionConfig) -> None:
        """UsageError for an env other than the sim bridge's, or a K too small for its task."""
        if "env" in values and self._sim_env not in (None, new.env):
            raise UsageError(f"env {new.env} refused: the sim bridge runs {self._sim_env} (its "
                             f"episode status), and this node follows it; set the sim bridge's "
                             f"env instead")
        n = self._task_objects
        if "num_slots" in values and new.num_slots and n is not None and new.num_slots <= n:
            raise UsageError(f"num_slots {new.num_slots} refused: the running task's {n} objects "
                             f"and the background need {n + 1} slots; 0 follows each task")

    def _config_values(self) -> dict:
        return {name: getattr(self.config, name) for name in PARAMS}

    def _on_goal_publisher(self, event) -> None:
        """A goal publisher whose QoS cannot reach the latched goal subscription (once, as info
        rather than rclpy's warning: perception reads the goal from the sim bridge)."""
        self._log_once("a goal publisher offers a QoS this latched subscription cannot take (as "
                       "`ros2 topic pub` does); the sim bridge adopts its goals and re-publishes "
                       "them latched, which perception reads", level="info")

    # ---- the task -------------------------------------------------------------------------------
    def on_status(self, msg: DiagnosticArray) -> None:
        """The sim bridge's episode status, the task its next frames show: perception follows its
        env (:meth:`_follow`); its object count sets K (:attr:`num_slots`) and its image size the
        side ``image_size`` 0 takes; a new K or side encodes the newest goal and frame again. A
        ``num_slots`` that cannot hold the task is one warning per task."""
        try:
            status = msg_to_status(msg)
        except CodecError as exc:
            self._log_once(f"episode status dropped: {exc}")
            return
        if status.episode < 0:
            return
        before = self.config.env, self.num_slots, self._image_side()
        if (status.env, status.image_size) != (self._sim_env, self._task_side):
            # a new world: the frames of the task before are not encoded again for it
            self.mailbox.forget(lambda m: stamp_ns(m) < status.goal_stamp_ns)
        self._follow(status.env)
        self._task_objects = status.objects
        self._task_side = status.image_size
        need, k = (status.objects or 0) + 1, self.config.num_slots
        if k and k < need and status.episode != self._warned_episode:
            self._warned_episode = status.episode
            self.get_logger().warning(
                f"num_slots {k} cannot hold episode {status.episode}: its {status.objects} "
                f"objects and the background need {need} slots; set num_slots to {need}, or to 0 "
                f"to follow each task")
        if (self.config.env, self.num_slots, self._image_side()) != before:
            self.mailbox.restart()  # the goal's slot states must have the task's K too

    def _follow(self, env: str) -> None:
        """Run the sim bridge's ``env`` (the ``env`` parameter set as a user would: the shipped
        checkpoint of that env, its image rule); where perception cannot (a checkpoint of another
        env set explicitly, or it fails to load) one error line per env, and the task's frames
        are not encoded (their slot states would be another env's)."""
        self._sim_env = env
        if env == self.config.env:
            self._serving = True
            return
        reason = None
        trained = self._model.meta.get("env") if self._model is not None else None
        if self.config.checkpoint and (trained is None
                                       or _checkpoint_env(trained) != _checkpoint_env(env)):
            trained = trained or "no named env"
            reason = (f"its checkpoint {self.config.checkpoint} is for {trained}; set a "
                      f"checkpoint of {env}, or none (the shipped one)")
        else:
            result = self.set_parameters([Parameter("env", value=env)])[0]
            reason = None if result.successful else result.reason
        self._serving = reason is None
        if reason is not None:
            self._log_once(f"perception cannot follow the sim bridge to env {env}: {reason}; "
                           f"its frames are not encoded")
        else:
            self.get_logger().info(f"perception follows the sim bridge to env {env}")

    # ---- images ---------------------------------------------------------------------------------
    def on_image(self, stream: str, msg: Image) -> None:
        self.mailbox.put(stream, msg, time.monotonic())

    def _work(self) -> None:
        while (batch := self.mailbox.take()) is not None:
            try:
                self.encode(batch)
            except Exception as exc:  # noqa: BLE001 - the worker must outlive any one batch
                self.get_logger().error(f"perception worker: {type(exc).__name__}: {exc}",
                                        throttle_duration_sec=5.0)

    def _log_once(self, text: str, detail: str = "", level: str = "error") -> None:
        """Log ``text`` (plus ``detail``, which does not count) the first time only."""
        if text not in self._logged:
            self._logged.add(text)
            getattr(self.get_logger(), level)(text + detail)

    def _decode(self, stream: str, msg: Image, config: PerceptionConfig | None = None,
                log: bool = True) -> np.ndarray:
        """The image of ``msg`` if it meets the size rule (module docstring) of ``config``
        (default: the one in force); CodecError otherwise."""
        side = self._image_side(config)
        if side is not None:
            return msg_to_image(msg, expected_size=(side, side))
        img = msg_to_image(msg)
        if img.shape[0] != img.shape[1] or img.shape[0] < 16:
            raise CodecError(f"image is {img.shape[0]}x{img.shape[1]}, expected a square of 16 px "
                             f"or more")
        if log and f"size {img.shape[0]}" not in self._logged:
            self._logged.add(f"size {img.shape[0]}")
            side = self._model.image_size if self._model else "?"
            self.get_logger().info(f"{stream} images of {img.shape[0]}x{img.shape[1]} are resized "
                                   f"to the model's {side} px input")
        return img

    def _image_side(self, config: PerceptionConfig | None = None) -> int | None:
        """The side of the images ``config`` (default: the one in force) accepts: with
        ``image_size`` 0 the sim bridge's (its episode status) once known; None: any."""
        config = config or self.config
        if config.image_size == 0 and self._task_side is not None:
            return self._task_side
        return config.image_side

    def encode(self, batch: list[tuple[str, Image, float]]) -> None:
        """Decode a batch the mailbox handed over ((stream, message, receive time) each), encode
        its new images in one dSLATE call, publish their slot states (the worker's step)."""
        if not self._serving:
            return  # the sim bridge runs an env this node cannot follow (logged once)
        items = []
        for stream, msg, received in batch:
            stamp = stamp_ns(msg)
            if self.mailbox.is_repeat(stream, stamp):
                continue  # the same observation again
            if self.mailbox.went_back(stream, stamp):
                self._log_once(f"{stream} stamps went back; encoding the new frames anyway",
                               f" (first: {stamp} ns after {self.mailbox.last_stamp(stream)} ns)")
            try:
                items.append((stream, msg, received, self._decode(stream, msg)))
            except CodecError as exc:
                self._log_once(f"{stream} image refused: {exc}")
        if not items:
            return
        model = self._model
        if model is None:
            self.get_logger().error("images dropped: no perception model loaded",
                                    throttle_duration_sec=5.0)
            return
        # one dSLATE call per image size
        for shape in dict.fromkeys(img.shape for *_, img in items):
            self._publish(model, [item for item in items if item[3].shape == shape])

    def _publish(self, model, items: list) -> None:
        try:
            entities = model.encode(np.stack([img for *_, img in items]),
                                    num_slots=self.num_slots)
        except (ValueError, RuntimeError) as exc:
            self.get_logger().error(f"perception failed on {len(items)} image(s): {exc}",
                                    throttle_duration_sec=5.0)
            return
        for i, (stream, msg, received, _) in enumerate(items):
            self.mailbox.encoded(stream, stamp_ns(msg))
            self.slot_publishers[stream].publish(entities_to_msg(entities[i], stamp_ns(msg),
                                                       msg.header.frame_id))
            self.latency_ms.append(1000.0 * (time.monotonic() - received))
        self._annotate(items, entities)
        self._maybe_overlay(items, entities)

    def _annotate(self, items: list, entities) -> None:
        """Each camera frame's slot centres as an image marker stamped like it, after its slot
        states went out (``annotations``; the overlay's label positions)."""
        if not self.config.annotations:
            return
        for i, (stream, msg, _, img) in enumerate(items):
            if stream == "camera":
                try:
                    slots, centres = slot_centres(entities[i].attn, *img.shape[:2])
                except ValueError as exc:
                    self._log_once(f"no slot annotations: {exc}")
                    continue
                self.annotation_publisher.publish(slots_to_image_marker(
                    slots, centres, stamp_ns(msg), msg.header.frame_id))

    def _maybe_overlay(self, items: list, entities) -> None:
        """The newest camera frame's slot-mask overlay (``ha_perception.overlay``), after its slot
        states went out, at most once per ``overlay_period`` s (0: never)."""
        period, now = float(self.get_parameter("overlay_period").value), time.monotonic()
        cams = [i for i, item in enumerate(items) if item[0] == "camera"]
        if period <= 0 or not cams or now - self._overlay_at < period:
            return
        self._overlay_at = now
        _, msg, _, img = items[cams[-1]]
        try:
            picture = slot_overlay(img, entities[cams[-1]].attn)
        except ValueError as exc:
            self._log_once(f"no slot overlay: {exc}")
            return
        self.overlay_publisher.publish(image_to_msg(picture, stamp_ns(msg), msg.header.frame_id))

    def destroy_node(self) -> None:
        self.mailbox.stop()
        self.worker.join(timeout=10.0)
        super().destroy_node()


def _checkpoint_env(env: str) -> str:
    """The env whose checkpoint ``env`` uses (envs that look alike share one)."""
    return ENVS[env].checkpoint_env if env in ENVS else env


def main(args=None) -> int:
    """``ros2 run ha_perception perception --ros-args -p checkpoint:=/path/to/ckpt``."""
    return run_node(PerceptionNode, "perception", args, PerceptionConfig)


if __name__ == "__main__":
    sys.exit(main())
