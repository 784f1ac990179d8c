#!/usr/bin/env python3
"""Benchmark the ROS 2 stack: image -> action latency and node CPU use, nodes as separate
processes.

    .venv/bin/python benchmarks/bench_stack.py [--checkpoint DIR] [--graph DIR] [--steps 200]
        [--out out/bench]

1. **Latency.** sim_bridge, perception and planner (``mode:=auto``) run as three processes on this
   host. The sim stamps each camera image when it exists; the benchmark listens on the action topic
   and measures arrival time minus the action's stamp (the stamp of the observation it was chosen
   for), i.e. camera image -> perception -> planner -> action, over whole episodes.
2. **CPU under a flood.** The sim idles while this script publishes fresh 64x64 camera frames at
   ``--flood-hz`` (30) for ``--flood-seconds``; each node's CPU time (``/proc/<pid>/stat``) over
   that window is reported as % of one core, with how many frames perception turned into slot
   states and how long each took (image stamp -> slot states arriving here).

Without a shipped checkpoint an untrained dSLATE of the ``cpu`` preset is written to ``--out``
(inference cost does not depend on training), and without a shipped graph a small block-rearrange
oracle graph is built there; both are said in the output. Results go to ``<out>/bench_stack.json``.
"""
import argparse
import json
import os
import sys
import time
from pathlib import Path

from ha_msgs_py.fields import doc_summary
from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # before rclpy is imported

import numpy as np  # noqa: E402


def _checkpoint(arg: str, out: Path) -> str:
    from ha_perception.api import default_checkpoint

    if arg or default_checkpoint("block-rearrange").is_dir():
        return arg or str(default_checkpoint("block-rearrange"))
    from ha_perception.checkpoint import FORMAT, atomic_save
    from ha_perception.config import config_to_dict, named_config
    from ha_perception.model import build_model

    cfg, _ = named_config("cpu")
    path = out / "untrained-dslate"
    path.mkdir(parents=True, exist_ok=True)
    (path / "config.json").write_text(json.dumps({"format": FORMAT, "model": config_to_dict(cfg)}))
    atomic_save({"model": build_model(cfg).state_dict()}, path / "model.pt")
    print(f"no shipped checkpoint: using an untrained cpu-preset dSLATE ({path})")
    return str(path)


def _graph(arg: str, out: Path) -> str:
    from ha_planner.shipped import default_graph_dir

    if arg or default_graph_dir("block-rearrange", "dslate").is_dir():
        return arg or str(default_graph_dir("block-rearrange", "dslate"))
    from ha_msgs_py.envs import env_spec
    from ha_planner.build import build_graph_from_arrays
    from ha_planner.graph_files import save_graph
    from ha_planner.graph_meta import GraphConfig
    from ha_sim_bridge.dataset import generate
    from ha_sim_bridge.oracle import dataset_entities

    ds = generate("block-rearrange", out / "oracle-data", episodes=250, num_objects=4,
                  progress=False)
    arrays = ds.load(("segmentation", "actions", "moved", "positions", "heights", "colors",
                      "mesh_ids"))
    ent = dataset_entities(arrays, ds.meta["workspace_low"], ds.meta["workspace_high"],
                           state=env_spec(ds.meta["env"]).oracle_state)
    graph = build_graph_from_arrays(ent, arrays["actions"], GraphConfig("attn", 16),
                                    moved=arrays["moved"])
    print(f"no shipped graph: using a small block-rearrange oracle graph ({out / 'oracle-graph'})")
    return str(save_graph(graph, out / "oracle-graph"))


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Bench:
    """The benchmark's own node: reset client, action and slot-state listeners, flood publisher."""

    def __init__(self, context):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from rclpy.node import Node
        from sensor_msgs.msg import Image, PointCloud2
        from std_srvs.srv import Trigger

        from ha_msgs_py import qos, topics
        from ha_msgs_py.codecs import msg_to_status

        self.node = Node("bench_stack", context=context)
        self.latency_ms: list[float] = []
        self.entities = 0
        self.entity_latency_ms: list[float] = []
        self.last_stamp = -1
        self.status = None
        self.reset = self.node.create_client(Trigger, topics.RESET_SERVICE)
        self.camera = self.node.create_publisher(Image, topics.CAMERA_IMAGE, qos.CAMERA)
        self.node.create_subscription(PoseArray, topics.ACTION, self._on_action, qos.ACTION)
        self.node.create_subscription(PointCloud2, topics.CURRENT_ENTITIES, self._on_entities,
                                      qos.LATCHED)
        self.node.create_subscription(DiagnosticArray, topics.EPISODE_STATUS,
                                      lambda m: setattr(self, "status", msg_to_status(m)),
                                      qos.LATCHED)

    def _on_action(self, msg) -> None:
        from ha_msgs_py.codecs import stamp_ns

        self.latency_ms.append((time.time_ns() - stamp_ns(msg)) / 1e6)

    def _on_entities(self, msg) -> None:
        from ha_msgs_py.codecs import stamp_ns

        self.entities += 1
        self.last_stamp = stamp_ns(msg)
        self.entity_latency_ms.append((time.time_ns() - self.last_stamp) / 1e6)


def _spin_until(executor, node, predicate, timeout: float, group, what: str) -> None:
    from rclpy.task import Future

    future = Future()

    def check():
        group.check_alive()
        if not future.done() and predicate():
            future.set_result(True)

    timer = node.create_timer(0.005, check)
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    node.destroy_timer(timer)
    if not future.done():
        raise RuntimeError(f"timed out waiting for {what}")


def run(args) -> dict:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import Trigger

    from ha_lab.cli.launch import NodeGroup, NodeSpec
    from ha_msgs_py.codecs import image_to_msg

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt, graph = _checkpoint(args.checkpoint, out), _graph(args.graph, out)
    specs = [NodeSpec("sim_bridge", "ha_sim_bridge.node",
                      (("objects", args.objects), ("autostart", False),
                        ("republish_period", 0.0))),
             NodeSpec("perception", "ha_perception.node",
                      (("checkpoint", ckpt), ("num_slots", args.objects + 1))),
             NodeSpec("planner", "ha_planner.node",
                      (("graph", graph), ("entities", "dslate"), ("mode", "auto")))]
    with NodeGroup(specs, out / "logs") as group:
        ctx = Context()
        rclpy.init(context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        bench = Bench(ctx)
        executor.add_node(bench.node)
        try:
            node = bench.node
            _spin_until(executor, node, lambda: bench.reset.service_is_ready()
                        and node.count_subscribers("ha/camera/image") >= 1
                        and node.count_publishers("ha/action") >= 1, 90, group, "the nodes")
            while len(bench.latency_ms) < args.steps:  # latency: whole episodes until enough steps
                future = bench.reset.call_async(Trigger.Request())
                _spin_until(executor, node, future.done, 30, group, "reset")
                episode = json.loads(future.result().message)["episode"]
                _spin_until(executor, node,
                            lambda: bench.status is not None and bench.status.episode == episode
                            and bench.status.done, 120, group, f"episode {episode}")
            lat = np.array(bench.latency_ms)
            cpu0 = {s.name: _cpu_seconds(group.procs[s.name].pid) for s in specs}
            bench.entities, bench.entity_latency_ms = 0, []
            t0, sent, hz = time.monotonic(), 0, args.flood_hz  # flood: fresh frames at hz
            rng = np.random.default_rng(0)
            frames = rng.integers(0, 256, size=(8, 64, 64, 3), dtype=np.uint8)
            while time.monotonic() - t0 < args.flood_seconds:
                _spin_until(executor, node, lambda: time.monotonic() >= t0 + sent / hz, 1.0, group,
                            "tick")
                last = time.time_ns()
                bench.camera.publish(image_to_msg(frames[sent % 8], last))
                sent += 1
            wall = time.monotonic() - t0
            _spin_until(executor, node, lambda: bench.last_stamp >= last, 10.0, group,
                        "the newest frame's slot states")
            flood_lat = np.array(bench.entity_latency_ms or [np.nan])
            cpu = {k: 100.0 * (_cpu_seconds(group.procs[k].pid) - v) / wall
                   for k, v in cpu0.items()}
        finally:
            executor.shutdown()
            bench.node.destroy_node()
            rclpy.try_shutdown(context=ctx)
    return {"steps": int(len(lat)), "latency_ms": {"p50": float(np.percentile(lat, 50)),
                                                    "p99": float(np.percentile(lat, 99)),
                                                   "max": float(lat.max())},
            "flood": {"hz": hz, "seconds": round(wall, 2), "frames": sent,
                      "slot_states": bench.entities,
                      "image_to_slot_states_ms": {"p50": float(np.percentile(flood_lat, 50)),
                                                  "p99": float(np.percentile(flood_lat, 99))},
                      "cpu_percent_of_one_core": {k: round(v, 1) for k, v in cpu.items()}},
            "checkpoint": ckpt, "graph": graph, "objects": args.objects, "cpus": os.cpu_count()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=doc_summary(__doc__))
    p.add_argument("--checkpoint", default="",
                   help="dSLATE checkpoint (default: shipped, else untrained)")
    p.add_argument("--graph", default="",
                   help="graph directory (default: shipped, else a small oracle graph)")
    p.add_argument("--objects", type=int, default=5)
    p.add_argument("--steps", type=int, default=200,
                   help="at least this many actions for the latency")
    p.add_argument("--flood-seconds", type=float, default=10.0)
    p.add_argument("--flood-hz", type=float, default=30.0, help="camera rate of the flood")
    p.add_argument("--out", default="out/bench")
    args = p.parse_args(argv)
    result = run(args)
    lat, flood = result["latency_ms"], result["flood"]
    print(f"image -> action latency over {result['steps']} steps: p50 {lat['p50']:.1f} ms, p99 "
          f"{lat['p99']:.1f} ms "
          f"(goal p50 <= 30 ms: {'met' if lat['p50'] <= 30 else 'NOT met'})")
    fl = flood["image_to_slot_states_ms"]
    print(f"{flood['hz']:g} Hz camera flood for {flood['seconds']} s: "
          f"{flood['slot_states']}/{flood['frames']} "
          f"frames encoded, image -> slot states p50 {fl['p50']:.1f} ms, p99 {fl['p99']:.1f} ms; "
          f"CPU % of one core: {flood['cpu_percent_of_one_core']}")
    path = Path(args.out) / "bench_stack.json"
    write_json(path, result | {"provenance": provenance()})  # a NaN refused, not written
    print(f"results: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
