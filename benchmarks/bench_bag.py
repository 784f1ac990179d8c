"""Bag writer cost: ``ha_lab.bag.BagWriter`` against the rosbags writer it replaced (run by hand).

    .venv/bin/python benchmarks/bench_bag.py [--writes 2000] [--rounds 3] [--out DIR]

Per round and writer: a new bag of one camera topic, ``--writes`` writes of the CDR of a 64x64
rgb8 Image (12.3 kB), each write timed on its own (p50, p99, max), then the close; and for ours
the chunk sizes 64 KiB, 256 KiB (shipped) and 1 MiB, the read of the finished bag
(``read_bag``) and of the same bag without metadata.yaml and footer (the scan a crash leaves),
and the shipped chunk size with an fsync after every chunk instead of at most one a second.
The rosbags writer is the one ``ha_lab.bag`` used before (rosbag2 format 9, its MCAP storage
plugin, whole 1 MiB chunks written only at close of each chunk into a buffered file). Writes
``benchmarks/results/bag.json`` and prints a markdown table.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance

RESULTS = Path(__file__).resolve().parent / "results"
TOPIC = "/ha/camera/image"


def _image() -> bytes:
    from rclpy.serialization import serialize_message

    from ha_msgs_py.codecs import image_to_msg

    rng = np.random.default_rng(0)
    return serialize_message(image_to_msg(rng.integers(0, 256, (64, 64, 3), np.uint8), 5))


def _ours(path: Path, chunk_size: int, sync_period: float | None = None):
    from ha_lab import bag
    from ha_msgs_py import qos

    shipped = bag.SYNC_PERIOD_S
    bag.SYNC_PERIOD_S = shipped if sync_period is None else sync_period
    try:
        w = bag.BagWriter(path, [(TOPIC, "sensor_msgs/msg/Image", qos.CAMERA)],
                          chunk_size=chunk_size, chunk_age=1e9)  # every chunk closes by size
    finally:
        bag.SYNC_PERIOD_S = shipped
    return lambda data, t: w.write(TOPIC, data, t), w.close


def _ours_every_chunk(path: Path, chunk_size: int):
    """Ours with an fsync after every chunk (the period 0)."""
    return _ours(path, chunk_size, sync_period=0.0)


def _rosbags(path: Path, chunk_size: int):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conn = w.add_connection(TOPIC, "sensor_msgs/msg/Image",
                            typestore=get_typestore(Stores.ROS2_JAZZY))
    return lambda data, t: w.write(conn, t, data), w.close


def _round(make, chunk_size: int, data: bytes, n: int, tmp: Path) -> tuple[dict, Path]:
    path = tmp / f"bag-{time.monotonic_ns()}"
    t = time.perf_counter()
    write, close = make(path, chunk_size)
    opened = time.perf_counter() - t
    times = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        write(data, 10**18 + i * 10**6)
        times[i] = time.perf_counter() - t
    t = time.perf_counter()
    close()
    closed = time.perf_counter() - t
    us = times * 1e6
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()), "open_ms": opened * 1e3, "close_ms": closed * 1e3}, path


def _reads(path: Path) -> dict:
    from ha_lab.bag import read_bag

    t = time.perf_counter()
    n = sum(1 for _ in read_bag(path, report=None))
    whole = time.perf_counter() - t
    (mcap,) = path.glob("*.mcap")
    (path / "metadata.yaml").unlink()
    os.truncate(mcap, mcap.stat().st_size - 100)
    t = time.perf_counter()
    m = sum(1 for _ in read_bag(path, report=None))
    recovered = time.perf_counter() - t
    return {"messages": n, "read_ms": whole * 1e3, "recovered": m,
            "read_unfinished_ms": recovered * 1e3}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--writes", type=int, default=2000)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--out", default=str(RESULTS))
    args = p.parse_args()
    data = _image()
    variants = [("ha_lab.bag, 64 KiB chunks", _ours, 64 << 10),
                ("ha_lab.bag, 256 KiB chunks (shipped)", _ours, 256 << 10),
                ("ha_lab.bag, 1 MiB chunks", _ours, 1 << 20),
                ("ha_lab.bag, 256 KiB chunks, fsync after every chunk", _ours_every_chunk,
                 256 << 10),
                ("rosbags (the writer before)", _rosbags, 1 << 20)]
    rows = {name: [] for name, *_ in variants}
    reads = []
    tmp = Path(tempfile.mkdtemp(prefix="bench-bag-"))
    try:
        for _ in range(args.rounds):  # interleaved, so that the machine's drift hits all alike
            for name, make, chunk in variants:
                row, path = _round(make, chunk, data, args.writes, tmp)
                rows[name].append(row)
                if "shipped" in name:
                    reads.append(_reads(path))
                shutil.rmtree(path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    summary = {name: {k: float(np.median([r[k] for r in rs])) for k in rs[0]}
               for name, rs in rows.items()}
    read = {k: float(np.median([r[k] for r in reads])) for k in reads[0]}
    out = {"writes": args.writes, "rounds": args.rounds, "message_bytes": len(data),
           "median_of_rounds": summary, "rounds_raw": rows, "read_2000": read,
           "machine": platform.platform(), "cpus": os.cpu_count(),
           "date": time.strftime("%Y-%m-%d"), **provenance()}
    Path(args.out).mkdir(parents=True, exist_ok=True)
    write_json(Path(args.out) / "bag.json", out)
    print("| writer | write p50 | write p99 | max | open | close |\n|---|---|---|---|---|---|")
    for name, s in summary.items():
        print(f"| {name} | {s['p50_us']:.1f} µs | {s['p99_us']:.0f} µs | {s['max_us']:.0f} µs | "
              f"{s['open_ms']:.1f} ms | {s['close_ms']:.1f} ms |")
    print(f"read_bag of the {read['messages']:.0f} messages: {read['read_ms']:.0f} ms; without "
          f"metadata.yaml and footer: {read['read_unfinished_ms']:.0f} ms "
          f"({read['recovered']:.0f} recovered)")


if __name__ == "__main__":
    main()
