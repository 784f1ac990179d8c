"""Bag import speed: ``ha data import --bag`` of a bag of N block-rearrange episodes (run by hand).

    .venv/bin/python benchmarks/bench_bag_import.py [--episodes 5000] [--source 200]

The bag is what the sim bridge publishes for each episode of a recorded run, written with
``ha_lab.bag.BagWriter`` (the recorder's writer): a reset's status, goal image and camera image
(and one re-publication of it), then per action the action stamped with its observation, the
new camera image, its status and the status's copy on ``/diagnostics``, and a re-publication of
the camera image. Its frames and actions are those of ``--source`` generated episodes, repeated
with new stamps up to ``--episodes``. The import runs as the ``ha`` command (its start-up
included) and its episodes are checked against the source's. The issue's target: 5,000
episodes in <= 2 minutes on the 2-core CPU machine. Writes benchmarks/results/bag-import.json.
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance

RESULTS = Path(__file__).resolve().parent / "results"
CAMERA, GOAL, ACTION = "/ha/camera/image", "/ha/goal/image", "/ha/action"
STATUS, DIAGNOSTICS = "/ha/episode/status", "/diagnostics"


def write_bag(path: Path, source: dict, episodes: int) -> int:
    """The bag of ``episodes`` episodes (module doc); returns its message count."""
    from rclpy.serialization import serialize_message

    from ha_lab.bag import BagWriter
    from ha_msgs_py import qos, topics
    from ha_msgs_py.codecs import EpisodeStatus, action_to_msg, image_to_msg, status_to_msg

    types = {"/" + i.name: i.type for i in topics.RECORDED}
    names = (CAMERA, GOAL, ACTION, STATUS, DIAGNOSTICS)
    writer = BagWriter(path, [(n, types[n], qos.qos_for(n[1:])) for n in names])
    clock, count = [1_000_000_000], [0]

    def put(topic: str, msg) -> None:
        clock[0] += 1000
        writer.write(topic, serialize_message(msg), clock[0])
        count[0] += 1

    images, actions = source["images"], source["actions"]
    t = images.shape[1]
    for e in range(episodes):
        i = e % len(images)
        stamps = [clock[0] + 10 * k + 5 for k in range(t)]

        def status(step: int) -> object:
            return status_to_msg(EpisodeStatus("block-rearrange", e, step, 8, "task",
                                               stamps[step], stamps[0] - 1, "moved" if step
                                               else "reset", False, False, objects=4,
                                               image_size=64), stamps[step] + 1)

        put(STATUS, status(0))
        put(GOAL, image_to_msg(images[i, -1], stamps[0] - 1))
        camera = image_to_msg(images[i, 0], stamps[0])
        put(CAMERA, camera)
        put(CAMERA, camera)
        for k in range(t - 1):
            put(ACTION, action_to_msg(actions[i, k], stamps[k]))
            camera = image_to_msg(images[i, k + 1], stamps[k + 1])
            put(CAMERA, camera)
            done = status(k + 1)
            put(STATUS, done)
            put(DIAGNOSTICS, done)
            put(CAMERA, camera)
    writer.close()
    return count[0]


def main() -> None:
    from ha_sim_bridge.dataset import OfflineDataset, generate

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--episodes", type=int, default=5000)
    p.add_argument("--source", type=int, default=200)
    p.add_argument("--out", default=str(RESULTS / "bag-import.json"))
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        source = generate("block-rearrange", tmp / "source", episodes=args.source,
                          progress=False).load(("images", "actions"))
        t1 = time.perf_counter()
        messages = write_bag(tmp / "bag", source, args.episodes)
        t2 = time.perf_counter()
        bag_mb = sum(f.stat().st_size for f in (tmp / "bag").iterdir()) / 2**20
        ha = str(Path(sys.executable).with_name("ha"))
        done = subprocess.run([ha, "data", "import", "--bag", str(tmp / "bag"), "--out",
                               str(tmp / "ds")], capture_output=True, text=True)
        t3 = time.perf_counter()
        if done.returncode:
            sys.exit(f"import failed: {done.stderr.strip()}")
        got = OfflineDataset(tmp / "ds").load(("images", "actions"))
        same = all(np.array_equal(got[k][e], source[k][e % args.source]) for k in got
                   for e in range(args.episodes))
        ds_mb = sum(f.stat().st_size for f in (tmp / "ds").iterdir()) / 2**20
    row = {"episodes": args.episodes, "source_episodes": args.source, "bag_messages": messages,
           "bag_mb": round(bag_mb, 1), "dataset_mb": round(ds_mb, 1),
           "generate_s": round(t1 - t0, 1), "write_bag_s": round(t2 - t1, 1),
           "import_s": round(t3 - t2, 1), "target_s": 120, "frames_and_actions_equal": same,
           "said": done.stdout.strip().replace(str(tmp / "bag"), "BAG"),
           "cpus": os.cpu_count(), "machine": platform.machine(),
           **provenance()}
    write_json(args.out, row)
    print(f"| episodes | bag | import (ha data import) | target | frames, actions equal |\n"
          f"|---|---|---|---|---|\n| {args.episodes} | {messages} messages, {bag_mb:.0f} MiB |"
          f" {row['import_s']} s | <= 120 s | {same} |")


if __name__ == "__main__":
    main()
