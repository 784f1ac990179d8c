"""The whole HA stack over ROS 2: sim bridge -> perception -> planner, run for whole episodes.

By default each node is its own process (``launch.NodeGroup``: one process group, clean stop on
SIGINT/SIGTERM, no orphans); ``in_process=True`` builds all nodes in this process on one executor.
A small driver node (:mod:`.driver`) then, per episode, calls the sim bridge's reset service and
spins until the (latched) episode status says the episode is over, or the planner refuses its
input (one line, at once); the planner runs in ``auto`` mode, so it acts on every new observation
by itself. With ``entities="oracle"`` the sim bridge publishes ground truth slot states and no
perception node runs. Each node runs the config :meth:`.stack_config.StackConfig.node_configs`
gives it, every field a ROS parameter.
"""
from __future__ import annotations

import signal
import threading
from dataclasses import asdict

import rclpy
import rclpy.logging
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.logging import LoggingSeverity
from rclpy.node import Node
from rclpy.parameter import Parameter

from ha_msgs_py import topics
from ha_msgs_py.codecs import EpisodeStatus, msg_to_status, stamp_ns
from ha_msgs_py.errors import OperationError

from .driver import EpisodeDriver
from .launch import NodeGroup, NodeSpec
from .stack_config import StackConfig

__all__ = ["mean_line", "node_parameters", "run_stack", "scored_mean"]


def node_parameters(cfg: StackConfig) -> dict[str, dict[str, object]]:
    """ROS parameters of each node of the stack: every field of its config as the stack runs it
    (perception only with dslate entities)."""
    return {name: asdict(config) for name, config in cfg.node_configs().items()}


_MODULES = {"sim_bridge": "ha_sim_bridge.node", "perception": "ha_perception.node",
            "planner": "ha_planner.node"}


def _build_nodes(cfg: StackConfig, context: Context, levels: dict) -> list[Node]:
    """The in-process nodes; their loggers' previous levels go into ``levels`` (restored after)."""
    from ha_planner.node import PlannerNode
    from ha_sim_bridge.node import SimBridgeNode

    classes = {"sim_bridge": SimBridgeNode, "planner": PlannerNode}
    if cfg.entities == "dslate":
        from ha_perception.node import PerceptionNode

        classes["perception"] = PerceptionNode
    for name in classes:  # before the nodes exist, so that their start-up lines obey it too
        levels[name] = rclpy.logging.get_logger_level(name)
        rclpy.logging.set_logger_level(name, LoggingSeverity.INFO if cfg.verbose
                                       else LoggingSeverity.WARN)
    built: list[Node] = []
    try:
        for name, p in node_parameters(cfg).items():
            built.append(classes[name](context=context, parameter_overrides=[
                Parameter(k, value=v) for k, v in p.items()]))
    except BaseException:  # those built before a refusal are destroyed, not left to the GC
        for node in reversed(built):
            node.destroy_node()
        raise
    return built


#: what the recorder waits to see before the first reset (the rest is latched, or follows them;
#: the planner draws markers only while something subscribes, so their publisher is waited for)
_RECORDER_WAITS = (topics.CAMERA_IMAGE, topics.EPISODE_STATUS, topics.ACTION, topics.MARKERS)


def _recorder(cfg: StackConfig, context: Context, levels: dict):
    """The recorder node of ``cfg.record`` (None without one), as quiet as the in-process nodes."""
    if not cfg.record:
        return None
    from ..recorder import RecorderNode

    levels.setdefault("recorder", rclpy.logging.get_logger_level("recorder"))
    rclpy.logging.set_logger_level("recorder", LoggingSeverity.INFO if cfg.verbose
                                   else LoggingSeverity.WARN)
    return RecorderNode(context=context, parameter_overrides=[Parameter("bag", value=cfg.record)])


def _finish_episode(driver, executor, recorder, status: EpisodeStatus, report) -> None:
    """Before the next reset: the final status, the slot states of the final observation (which
    perception may still be encoding) and, where the planner draws, the markers of its last
    action (published after it, on their own topic) are in the bag; a line says so if they never
    come."""
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import MarkerArray

    def newest(topic, msg_type):
        data = recorder.last.get(recorder.resolve_topic_name(topic))
        return None if data is None else deserialize_message(data, msg_type)

    def drew_last_action() -> bool:
        """The newest markers are those of the newest action (true where none were recorded:
        the planner does not draw)."""
        drawn = newest(topics.MARKERS, MarkerArray)
        if drawn is None:
            return True
        action = newest(topics.ACTION, PoseArray)
        return action is not None and any(stamp_ns(m) == stamp_ns(action)
                                          for m in drawn.markers[1:])

    def recorded() -> bool:
        if recorder.failure is not None:
            return True  # recording has stopped: nothing more will come
        final, slots = (newest(topics.EPISODE_STATUS, DiagnosticArray),
                        newest(topics.CURRENT_ENTITIES, PointCloud2))
        return (final is not None and msg_to_status(final) == status and slots is not None
                and stamp_ns(slots) == status.observation_stamp_ns and drew_last_action())

    try:
        driver.spin_until(executor, recorded, 10.0,
                          "the final status, slot states and markers")
    except OperationError as exc:
        report(f"bag {recorder.writer.path}: episode {status.episode} ends incomplete ({exc})")
    _say_unrecorded(recorder, report)


def _say_unrecorded(recorder, report) -> None:
    """One line, once, when the recorder has stopped (a failed write): the stack goes on."""
    failure = recorder.take_failure()
    if failure is not None:
        report(f"bag {recorder.writer.path}: {failure}; the stack runs on unrecorded")


class _Interrupts:
    """SIGINT and SIGTERM as KeyboardInterrupt while the stack runs, remembered: a signal that
    lands while rclpy's C++ calls back into Python comes out of pybind11 as another error
    ("Unable to convert call argument '0' to Python object"), which is still the interrupt."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> _Interrupts:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                current = signal.getsignal(sig)
                # SIGINT ignored (nohup, a script's & job) stays ignored
                if sig == signal.SIGTERM or current is signal.default_int_handler:
                    self._previous[sig] = signal.signal(sig, self._raise)
        return self

    def _raise(self, signum, frame) -> None:
        self.received = signum
        raise KeyboardInterrupt

    def __exit__(self, kind, exc, tb) -> bool:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        if self.received is not None and kind is not None and not issubclass(
                kind, KeyboardInterrupt):
            raise KeyboardInterrupt from exc
        return False


def scored_mean(results: list[EpisodeStatus], episodes: int) -> tuple[float | None, str]:
    """(the mean fractional success of the scored ``results`` of ``episodes`` run, None where
    none was scored; the note on the episodes left unscored, "" where none was): an episode
    replaced before its first status is not scored."""
    left = episodes - len(results)
    note = f" ({left} superseded before their first status, not scored)" if left else ""
    if not results:
        return None, note
    return sum(r.fractional_success for r in results) / len(results), note


def mean_line(results: list[EpisodeStatus], episodes: int) -> str:
    """The closing line over the scored ``results`` of ``episodes`` run (:func:`scored_mean`)."""
    mean, note = scored_mean(results, episodes)
    if mean is None:
        return (f"no episode of {episodes} was scored: each was superseded before its first "
                "status came")
    return f"mean fractional success over {len(results)} episodes: {mean:.2f}{note}"


def run_stack(cfg: StackConfig, report=print, gif: str | None = None) -> list[EpisodeStatus]:
    """Run ``cfg.episodes`` episodes through the stack; report one line per episode (see module
    doc). The list holds the scored episodes (:func:`mean_line`).

    SIGTERM is turned into KeyboardInterrupt while it runs (as SIGINT is), so that either signal
    stops the node processes before this returns; an error that a signal caused is the
    KeyboardInterrupt too (:class:`_Interrupts`).
    """
    with _Interrupts():
        return _run(cfg, report, gif)


def _run(cfg: StackConfig, report, gif: str | None) -> list[EpisodeStatus]:
    group = None
    if not cfg.in_process:
        specs = [NodeSpec(name, _MODULES[name], tuple(p.items()))
                 for name, p in node_parameters(cfg).items()]
        group = NodeGroup(specs, cfg.log_dir)  # started once the recorder has its bag
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes: list[Node] = []
    levels: dict[str, LoggingSeverity] = {}
    try:
        nodes = _build_nodes(cfg, context, levels) if cfg.in_process else []
        driver = EpisodeDriver(alive=group.check_alive if group else None, record=gif is not None,
                               context=context)
        nodes.append(driver)
        # a bag path that cannot be written is refused before any node process starts (one
        # stopped while Python imports it leaves a KeyboardInterrupt traceback in its log)
        recorder = _recorder(cfg, context, levels)
        if recorder is not None:
            nodes.append(recorder)
        if group is not None:
            group.start()
        for node in nodes:
            executor.add_node(node)
        driver.wait_ready(executor, cfg.startup_timeout, perception=cfg.entities == "dslate")
        if recorder is not None:
            driver.spin_until(executor, lambda: recorder.publishers_seen(_RECORDER_WAITS),
                              cfg.startup_timeout, "the recorder to see the stack's publishers")
        results = []
        for i in range(cfg.episodes):
            status = driver.run_episode(executor, cfg.episode_timeout)
            if status is None:
                report(f"episode {i + 1}/{cfg.episodes} ({cfg.env}): superseded by episode "
                       f"{driver.superseded_by} before its first status came (an external goal "
                       "or another client's reset); not scored")
                continue
            if recorder is not None:
                _finish_episode(driver, executor, recorder, status, report)
            results.append(status)
            # the env and count the episode ran with (a reconfiguration may have changed them)
            report(f"episode {i + 1}/{cfg.episodes} ({status.env}, {status.objects} objects, "
                   f"{cfg.entities} entities): "
                   f"fractional success {status.fractional_success:.2f}, {status.step} steps, "
                   f"{'solved' if status.terminated else 'not solved'}"
                   + (f" (superseded by episode {driver.superseded_by}: an external goal or "
                      f"another client's reset)" if driver.superseded_by is not None else ""))
        if gif is not None and driver.frames:
            from ha_sim_bridge.episode import write_gif

            write_gif(gif, driver.frames)
            report(f"GIF (observation | goal) of {len(driver.frames)} frames: {gif}")
        if recorder is not None:
            recorder.close()
            _say_unrecorded(recorder, report)
            report(f"bag of {recorder.writer.saved} messages: {cfg.record}"
                   + (" (incomplete: see above)" if recorder.failure else ""))
        return results
    finally:
        executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        for name, level in levels.items():  # a library call leaves the process's logging as it was
            rclpy.logging.set_logger_level(name, level)
        if group is not None:
            group.stop()
