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

3. **What recording and the viewers cost** (``--compare``, instead of 1 and 2). The latency of 1,
   in the same run, for the stack with neither (``base``: no recorder, no overlay, no image
   annotations; the planner's latched markers always go out, after each action), with a
   recorder process writing every topic into a bag (``record``: ``ha_lab.recorder``), with
   perception's slot-mask overlay every 0.5 s, its image annotations on every frame and
   something subscribed to the markers, overlay and annotations (``viz``), and with all of it
   (``all``: what ``ha demo --record`` runs, watched). Each variant starts its own node
   processes, ``--rounds`` times, interleaved (base, record, viz, all, base, ...), ``--steps``
   actions per round; the off path's own cost (a parameter read per frame) is timed apart, and
   so is each piece's own CPU time (the overlay, the annotations, the markers, a bag write). An
   episode that has not ended after 60 s (the planner gave up on refused actions) is counted
   and a new task reset.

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


#: --compare's variants: (recorder process, overlay_period (0: off), image annotations, a viewer
#: subscribed to the markers, overlay and annotations)
VARIANTS = {"base": (False, 0.0, False, False), "record": (True, 0.0, False, False),
            "viz": (False, 0.5, True, True), "all": (True, 0.5, True, True)}


def _variant_latency(args, ckpt: str, graph: str, name: str, bag: Path) -> dict:
    """Image -> action latency (ms) of whole episodes on a fresh stack of variant ``name``."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image
    from std_srvs.srv import Trigger
    from visualization_msgs.msg import ImageMarker, MarkerArray

    from ha_lab.cli.launch import NodeGroup, NodeSpec
    from ha_msgs_py import qos, topics

    record, overlay, annotations, viz = VARIANTS[name]
    specs = [NodeSpec("sim_bridge", "ha_sim_bridge.node",
                      (("objects", args.objects), ("autostart", False),
                       ("republish_period", 0.0))),
             NodeSpec("perception", "ha_perception.node",
                      (("checkpoint", ckpt), ("num_slots", args.objects + 1),
                       ("overlay_period", overlay), ("annotations", annotations))),
             NodeSpec("planner", "ha_planner.node",
                      (("graph", graph), ("entities", "dslate"), ("mode", "auto")))]
    if record:
        specs.append(NodeSpec("recorder", "ha_lab.recorder", (("bag", str(bag)),)))
    seen = {"markers": 0, "overlays": 0, "annotations": 0, "stuck_episodes": 0}
    with NodeGroup(specs, Path(args.out) / "logs" / name) as group:
        ctx = Context()
        rclpy.init(context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        bench = Bench(ctx)
        node = bench.node
        if viz:  # what RViz or Foxglove would do
            node.create_subscription(MarkerArray, topics.MARKERS,
                                     lambda m: seen.__setitem__("markers", seen["markers"] + 1),
                                     qos.LATCHED)
            node.create_subscription(Image, topics.SLOT_OVERLAY,
                                     lambda m: seen.__setitem__("overlays", seen["overlays"] + 1),
                                     qos.LATCHED)
            node.create_subscription(
                ImageMarker, topics.SLOT_ANNOTATIONS,
                lambda m: seen.__setitem__("annotations", seen["annotations"] + 1), qos.LATCHED)
        executor.add_node(node)
        try:
            want_cam = 2 if record else 1
            _spin_until(executor, node, lambda: bench.reset.service_is_ready()
                        and node.count_subscribers("ha/camera/image") >= want_cam
                        and node.count_publishers("ha/action") >= 1
                        and (not viz or node.count_publishers(topics.MARKERS) >= 1), 90, group,
                        "the nodes")
            while len(bench.latency_ms) < args.steps:
                future = bench.reset.call_async(Trigger.Request())
                _spin_until(executor, node, future.done, 30, group, "reset")
                episode = json.loads(future.result().message)["episode"]
                try:
                    _spin_until(executor, node,
                                lambda: bench.status is not None
                                and bench.status.episode == episode and bench.status.done, 60,
                                group, f"episode {episode}")
                except RuntimeError:  # the planner gave up on a refused action: a new task
                    seen["stuck_episodes"] += 1
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)
    return {"latency_ms": bench.latency_ms, **seen}


def _off_path_us() -> dict:
    """What the overlay costs per frame when off: a parameter read."""
    import timeit

    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = Node("bench_off_path", context=ctx)
        node.declare_parameter("overlay_period", 0.0)
        n = 20000
        read = timeit.timeit(lambda: node.get_parameter("overlay_period").value, number=n)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return {"overlay_parameter_read": 1e6 * read / n}


def _component_ms(graph: str, objects: int, out: Path) -> dict:
    """CPU time of each piece on its own (median of 200 calls, ms): the overlay and the image
    annotations of a 64x64 frame with the graph's tokens, the markers of K = objects + 1 slots on
    ``graph``, and a bag write of a 64x64 camera image."""
    import timeit

    from rclpy.serialization import serialize_message

    from ha_lab.bag import BagWriter
    from ha_msgs_py import qos, topics
    from ha_msgs_py.codecs import image_to_msg, slots_to_image_marker
    from ha_msgs_py.entities import Entities
    from ha_perception.overlay import slot_centres, slot_overlay
    from ha_planner.graph_files import load_graph
    from ha_planner.markers import planner_markers

    rng = np.random.default_rng(0)
    k, g = objects + 1, load_graph(graph)
    img = rng.integers(0, 256, size=(64, 64, 3), dtype=np.uint8)
    attn = np.zeros((k, g.node_mean_attn.shape[1]), np.float32)
    for i in range(k - 1):  # an object per slot, the last slot the background
        attn[i, rng.choice(attn.shape[1], 8, replace=False)] = 1.0
    attn[k - 1] = 1.0 - attn[: k - 1].sum(0).clip(0, 1)
    ent = Entities(rng.normal(size=(k, 8)), rng.normal(size=(k, 4)), attn)
    data = serialize_message(image_to_msg(img, 1))
    bag = BagWriter(out / "component-bag", [("/" + topics.CAMERA_IMAGE, "sensor_msgs/msg/Image",
                                             qos.CAMERA)])

    def median(fn) -> float:
        return 1e3 * float(np.median(timeit.repeat(fn, number=1, repeat=200)))

    try:
        return {"overlay": median(lambda: image_to_msg(slot_overlay(img, attn), 1)),
                "annotations": median(
                    lambda: slots_to_image_marker(*slot_centres(attn, 64, 64), 1)),
                "markers": median(lambda: planner_markers(g, ent, ent, np.ones(6), "edge", 1)),
                "bag_write_camera_image": median(
                    lambda: bag.write("/" + topics.CAMERA_IMAGE, data, 1))}
    finally:
        bag.close()


def compare(args) -> dict:
    """--compare (module doc, 3)."""
    import shutil

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt, graph = _checkpoint(args.checkpoint, out), _graph(args.graph, out)
    bags = out / "bags"
    shutil.rmtree(bags, ignore_errors=True)
    lat: dict[str, list[float]] = {name: [] for name in VARIANTS}
    keys = ("markers", "overlays", "annotations", "stuck_episodes")
    seen = {name: dict.fromkeys(keys, 0) for name in VARIANTS}
    for r in range(args.rounds):
        for name in VARIANTS:
            got = _variant_latency(args, ckpt, graph, name, bags / f"{name}-{r}")
            lat[name] += got["latency_ms"]
            seen[name] = {k: seen[name][k] + got[k] for k in keys}
            print(f"round {r + 1}/{args.rounds} {name}: {len(got['latency_ms'])} steps, p50 "
                  f"{np.percentile(got['latency_ms'], 50):.2f} ms")
    from ha_lab.bag import bag_counts

    recorded = sum(sum(bag_counts(b).values()) for b in sorted(bags.glob("record-*")))
    stats = {name: {"steps": len(v), "p50": float(np.percentile(v, 50)),
                    "p99": float(np.percentile(v, 99))} for name, v in lat.items()}
    base = stats["base"]["p50"]
    return {"variants": stats, "extra_p50_ms": {n: s["p50"] - base for n, s in stats.items()},
            "seen": seen, "recorded_messages": recorded,
            "off_path_us": _off_path_us(),
            "component_ms": _component_ms(graph, args.objects, bags),
            "rounds": args.rounds, "checkpoint": ckpt,
            "graph": graph, "objects": args.objects, "cpus": os.cpu_count()}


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
    p.add_argument("--compare", action="store_true",
                   help="latency with and without recording and the viewers (module doc, 3)")
    p.add_argument("--rounds", type=int, default=2, help="--compare: runs of each variant")
    args = p.parse_args(argv)
    if args.compare:
        result = compare(args)
        for name, s in result["variants"].items():
            print(f"{name}: image -> action over {s['steps']} steps: p50 {s['p50']:.2f} ms, p99 "
                  f"{s['p99']:.2f} ms (p50 {result['extra_p50_ms'][name]:+.2f} ms against base)")
        off = result["off_path_us"]
        print(f"off path per frame: parameter read {off['overlay_parameter_read']:.1f} µs; seen "
              f"{result['seen']}, the recorder wrote {result['recorded_messages']} messages")
        parts = result["component_ms"]
        print("on their own (median ms): " + ", ".join(f"{k} {v:.3f}" for k, v in parts.items()))
        path = Path(args.out) / "bench_stack_compare.json"
        path.write_text(json.dumps(result | {"provenance": provenance()}, indent=2))
        print(f"results: {path}")
        return 0
    result = run(args)
    lat, flood = result["latency_ms"], result["flood"]
    print(f"image -> action latency over {result['steps']} steps: p50 {lat['p50']:.1f} ms, p99 "
          f"{lat['p99']:.1f} ms "
          f"(target p50 <= 10 ms, p99 <= 25 ms: "
          f"{'met' if lat['p50'] <= 10 and lat['p99'] <= 25 else 'NOT met'})")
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
