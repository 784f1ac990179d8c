"""The whole path from a bag (issue 42, item 4): demonstrations recorded over ROS, imported,
against the generated dataset of the same seeds (run by hand).

    .venv/bin/python benchmarks/bench_own_data.py [--env block-rearrange] [--episodes 50]

In one process (an rclpy context of its own): the sim bridge node, the recorder node and a small
teleoperator that drives them over ROS alone, as a robot's operator would: per episode it sets
the sim bridge's ``seed`` parameter (through its parameter service) to ``SEED + e``, calls
``ha/reset``, and sends the env's
own dataset collector's moves (``collect_action``: random moves, or tabletop's demonstrations,
chosen on the scene the camera shows) on
``ha/action``, each stamped with the observation it was chosen for, waiting for the status of
each step. The bag is imported with ``ha data import --bag`` (its defaults) and compared, array
by array, with the episodes ``ha data generate``'s collector records (``record_episode``) on
the same env, objects and seeds, written as a dataset too; ``ha graph build --entities dslate``
(Alg. 1 on the shipped checkpoint) then builds a graph on each, and the two graph files are
compared array by array; with ``--eval-episodes`` each graph is also scored by ``ha eval`` (HA
on dSLATE entities, the same 3 evaluation seeds). Writes benchmarks/results/own-data-<env>.json.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance

RESULTS = Path(__file__).resolve().parent / "results"
#: episode e is reset with seed SEED + e (the sim bridge's seed parameter holds 31 bits, so not
#: ``ha data generate``'s episode_seed; the reference episodes are made with the same seeds)
SEED = 1000


def _wait(executor, predicate, timeout: float = 60.0) -> None:
    from rclpy.task import Future

    future, node = Future(), executor.get_nodes()[0]
    timer = node.create_timer(0.002, lambda: predicate() and not future.done()
                              and future.set_result(True))
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    node.destroy_timer(timer)
    if not future.done():
        raise TimeoutError("the sim bridge did not answer")


def record(bag: Path, env: str, objects: int, episodes: int, length: int) -> None:
    """Record ``episodes`` collector episodes over ROS into ``bag`` (module doc)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from std_srvs.srv import Trigger

    from ha_lab.recorder import RecorderNode
    from ha_msgs_py import qos, topics
    from ha_msgs_py.codecs import action_to_msg, msg_to_status
    from ha_msgs_py.envs import env_spec
    from ha_sim_bridge.collectors import collect_action
    from ha_sim_bridge.node import SimBridgeNode

    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    operator = Node("teleoperator", context=context)
    sim = SimBridgeNode(context=context, parameter_overrides=[
        Parameter("env", value=env), Parameter("objects", value=objects),
        Parameter("autostart", value=False)])
    recorder = RecorderNode(context=context, parameter_overrides=[Parameter("bag",
                                                                            value=str(bag))])
    for node in (operator, sim, recorder):
        executor.add_node(node)
    statuses: list = []
    operator.create_subscription(DiagnosticArray, topics.EPISODE_STATUS,
                                 lambda m: statuses.append(msg_to_status(m)), qos.LATCHED)
    act = operator.create_publisher(PoseArray, topics.ACTION, qos.ACTION)
    params = AsyncParameterClient(operator, "sim_bridge")
    reset = operator.create_client(Trigger, topics.RESET_SERVICE)
    _wait(executor, lambda: params.services_are_ready() and reset.service_is_ready()
          and recorder.publishers_seen([topics.CAMERA_IMAGE, topics.ACTION]))
    try:
        for e in range(episodes):
            done = params.set_parameters([Parameter("seed", value=SEED + e)])
            _wait(executor, done.done)
            if not done.result().results[0].successful:
                raise RuntimeError(f"seed refused: {done.result().results[0].reason}")
            answer = reset.call_async(Trigger.Request())
            _wait(executor, answer.done)
            _wait(executor, lambda: statuses and statuses[-1].episode == e)
            for step in range(1, length):
                # the env's dataset collector, on the scene the camera shows
                move = collect_action(sim.session.env, env_spec(env).collector, step - 1)
                act.publish(action_to_msg(move, sim.session.observation_stamp))
                _wait(executor, lambda: statuses[-1].episode == e and statuses[-1].step == step)
        _wait(executor, lambda: recorder.writer.counts.get("/" + topics.EPISODE_STATUS, 0)
              >= episodes * length)
    finally:
        recorder.close()
        for node in (recorder, sim, operator):
            node.destroy_node()
        rclpy.shutdown(context=context)


def _reference(out: Path, env_name: str, objects: int, episodes: int, length: int):
    """The episodes of the same seeds as ``ha data generate`` records them, as a dataset."""
    from ha_msgs_py.envs import env_spec
    from ha_sim_bridge.collectors import record_episode
    from ha_sim_bridge.dataset import FORMAT, write_dataset
    from ha_sim_bridge.envs import make_env

    env = make_env(env_name, num_objects=objects)
    meta = {"format": FORMAT, "env": env_name, "num_objects": objects, "episodes": episodes,
            "episode_length": length, "image_size": int(env.image_size), "seed": SEED,
            "shard_size": 250, "workspace_low": env.workspace_low.tolist(),
            "workspace_high": env.workspace_high.tolist(),
            "pick_threshold": float(env.pick_threshold)}
    try:
        collector = env_spec(env_name).collector
        return write_dataset(out, meta, (record_episode(env, SEED + e, length, collector)
                                         for e in range(episodes)))
    finally:
        env.close()


def _graph(ha: str, env: str, data: Path, out: Path) -> tuple[dict, str]:
    """(graph.npz's arrays, the build's last line) of ``ha graph build --entities dslate``."""
    done = subprocess.run([ha, "graph", "build", "--env", env, "--data", str(data),
                           "--entities", "dslate", "--out", str(out)], capture_output=True,
                          text=True, check=True)
    with np.load(out / "graph.npz", allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    return arrays, done.stdout.strip().splitlines()[-1].split(" written to ")[0]


def _score(ha: str, env: str, graph: Path, out: Path, episodes: int) -> dict:
    """``ha eval``'s row (mean fractional success and its s.e.) of HA with ``graph``."""
    import json

    subprocess.run([ha, "eval", "--env", env, "--entities", "dslate", "--graph", str(graph),
                    "--objects", "4", "--episodes", str(episodes), "--seeds", "3", "--out",
                    str(out), "--no-progress"], capture_output=True, text=True, check=True)
    (row,) = json.loads((out / "results.json").read_text())
    return {k: row[k] for k in ("mean", "se", "episodes", "seeds")}


def _same(a: tuple[dict, str], b: tuple[dict, str]) -> bool:
    return a[0].keys() == b[0].keys() and all(np.array_equal(a[0][k], b[0][k]) for k in a[0])


def main() -> None:
    from ha_sim_bridge.dataset import KEYS, OfflineDataset

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--env", default="block-rearrange")
    p.add_argument("--objects", type=int, default=4)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--eval-episodes", type=int, default=0,
                   help="ha eval episodes per seed (3 seeds) and graph; 0: no evaluation")
    p.add_argument("--out", default=None, help="result JSON (default: "
                                               "benchmarks/results/own-data-ENV.json)")
    args = p.parse_args()
    length = 5
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        record(tmp / "bag", args.env, args.objects, args.episodes, length)
        t1 = time.perf_counter()
        ha = str(Path(sys.executable).with_name("ha"))
        said = subprocess.run([ha, "data", "import", "--bag", str(tmp / "bag"), "--out",
                               str(tmp / "imported")], capture_output=True, text=True, check=True)
        t2 = time.perf_counter()
        generated = _reference(tmp / "generated", args.env, args.objects, args.episodes,
                               length).load(KEYS)
        t3 = time.perf_counter()
        graphs = [_graph(ha, args.env, tmp / name, tmp / f"graph-{name}")
                  for name in ("imported", "generated")]
        t4 = time.perf_counter()
        scores = {name: _score(ha, args.env, tmp / f"graph-{name}", tmp / f"eval-{name}",
                               args.eval_episodes)
                  for name in ("imported", "generated")} if args.eval_episodes else None
        imported = OfflineDataset(tmp / "imported").load(("images", "actions"))
    equal = {k: bool(np.array_equal(imported[k], generated[k])) for k in imported}
    differ = {k: int(np.sum(np.any((imported[k] != generated[k]).reshape(args.episodes, -1),
                                   axis=1))) for k in imported}
    row = {"env": args.env, "objects": args.objects, "episodes": args.episodes,
           "record_over_ros_s": round(t1 - t0, 1),
           "record_episodes_per_s": round(args.episodes / (t1 - t0), 2),
           "import_s": round(t2 - t1, 1), "reference_s": round(t3 - t2, 1),
           "graph_build_s_each": round((t4 - t3) / 2, 1), "graphs_equal": _same(*graphs),
           "graph_nodes_edges": graphs[0][1], "ha_eval_dslate": scores,
           "import_said": said.stdout.strip().replace(str(tmp / "bag"), "BAG"),
           "equal_to_generated": equal,
           "episodes_that_differ": differ, **provenance()}
    write_json(args.out or RESULTS / f"own-data-{args.env}.json", row)
    print(row)


if __name__ == "__main__":
    main()
