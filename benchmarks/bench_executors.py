#!/usr/bin/env python3
"""Throughput of the executors on this machine (run by hand, when the machine is quiet): the
full-protocol HA eval of block-rearrange on dSLATE entities (100 episodes x 10 seeds x 4 counts,
the shipped checkpoint and graph), as ``ha eval`` runs it, on

* ``process-1``: one process worker (in the command's own process);
* ``process-2``: the process pool at 2 workers;
* ``ray-2``: a real two-node Ray cluster of this machine, ``ray start --head --num-cpus 1``
  plus ``ray start --address HEAD --num-cpus 1``, each node in its own process group (stopped
  afterwards, group by group), joined through ``RAY_ADDRESS`` with ``--workers 2``;
* ``submitit-2``: submitit's local executor (each unit a job subprocess, 100 episodes),
  ``--workers 2``; in the first pass only.

    .venv/bin/python benchmarks/bench_executors.py [--runs process-1 process-2 ray-2 ...] \\
        [--episodes 100] [--seeds 10] [--out benchmarks/results]

Throughput is episodes per wall second of the whole command (start-up included); the rows of
every run are compared without their provenance (``ha_lab.eval.rows.measurement``). The load
average before and after each run is recorded: other jobs on the machine slow every run. Writes
``<out>/executors.json`` and ``.md``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ha_lab.eval.rows import measurement
from ha_msgs_py.fields import doc_summary
from ha_msgs_py.files import atomic_write_text, write_json
from ha_msgs_py.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
RUNS = ("process-1", "process-2", "ray-2", "submitit-2")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RayCluster:
    """Two Ray nodes of one CPU each on this machine, each ``ray start`` in its own session
    (so its daemons share one process group that :meth:`stop` ends)."""

    def __init__(self, tmp: Path, extra: tuple[str, ...] = ()) -> None:
        self.port, self.groups, self.tmp = _free_port(), [], tmp
        self.extra = tuple(extra)  #: more ``ray start`` flags for every node

    def _start(self, *args: str) -> None:
        done = subprocess.run([str(BIN / "ray"), "start", "--num-cpus", "1",
                               "--disable-usage-stats", *self.extra, *args],
                              capture_output=True,
                              text=True, start_new_session=True, timeout=120)
        if done.returncode != 0:
            raise RuntimeError(f"ray start failed: {done.stderr[-2000:]}")
        self.groups.append(self._group_of(args))

    def _group_of(self, args) -> int:
        """The process group of the raylet just started (the newest raylet's)."""
        out = subprocess.run(["ps", "-eo", "pid,pgid,lstart,comm", "--sort=start_time"],
                             capture_output=True, text=True).stdout.splitlines()
        raylets = [line.split() for line in out if line.strip().endswith("raylet")]
        return int(raylets[-1][1])

    def __enter__(self) -> str:
        self._start("--head", "--port", str(self.port), "--include-dashboard=false",
                    "--temp-dir", str(self.tmp))
        self._start("--address", f"127.0.0.1:{self.port}")
        return f"127.0.0.1:{self.port}"

    def __exit__(self, *exc) -> None:
        self.stop()

    def stop(self) -> None:
        for sig, wait in ((signal.SIGTERM, 15.0), (signal.SIGKILL, 5.0)):
            alive = [g for g in self.groups if _group_alive(g)]
            for g in alive:
                os.killpg(g, sig)
            deadline = time.monotonic() + wait
            while any(_group_alive(g) for g in alive) and time.monotonic() < deadline:
                time.sleep(0.2)
        self.groups = [g for g in self.groups if _group_alive(g)]


def _group_alive(group: int) -> bool:
    try:
        os.killpg(group, 0)
    except ProcessLookupError:
        return False
    return True


def _sample_load(loads: list, stop: threading.Event) -> None:
    """The 1-minute load average every 5 s until ``stop``."""
    while not stop.wait(5.0):
        loads.append(os.getloadavg()[0])


def _eval(name: str, args, out: Path, env: dict) -> dict:
    kind, workers = name.split("-")
    argv = [str(BIN / "ha"), "eval", "--env", "block-rearrange", "--method", "ha",
            "--entities", "dslate", "--episodes", str(args.episodes), "--seeds",
            str(args.seeds), "--workers", workers, "--no-progress", "--out", str(out / name)]
    if args.unit_episodes is not None:
        argv += ["--unit-episodes", str(args.unit_episodes)]
    if kind == "ray":
        argv += ["--executor", "ray"]
    if kind == "submitit":
        argv += ["--executor", "slurm", "--slurm-cluster", "local", "--slurm-folder",
                 str(out / "submitit")]
    load = os.getloadavg()[0]
    loads, stop = [], threading.Event()
    sampler = threading.Thread(target=_sample_load, args=(loads, stop), daemon=True)
    sampler.start()
    t0 = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t0
    stop.set()
    sampler.join()
    if done.returncode != 0:
        raise RuntimeError(f"{name} failed: {done.stderr[-3000:]}")
    rows = json.loads((out / name / "results.json").read_text())
    episodes = args.episodes * args.seeds * len(rows)
    result = {"run": name, "executor": rows[0]["executor"], "workers": int(workers),
              "wall_s": round(wall, 1), "episodes": episodes,
              "episodes_per_s": round(episodes / wall, 3), "load_before": round(load, 2),
              "load_during": round(sum(loads) / len(loads) if loads else load, 2),
              "load_after": round(os.getloadavg()[0], 2),
              "means": [r["mean"] for r in rows]}
    print(json.dumps(result), flush=True)
    return result | {"rows": [measurement(r) for r in rows]}


def _markdown(report: dict) -> str:
    best: dict[str, dict] = {}
    for r in report["runs"]:
        if r["run"] not in best or r["episodes_per_s"] > best[r["run"]]["episodes_per_s"]:
            best[r["run"]] = r
    one, pool = best.get("process-1"), best.get("process-2")
    lines = ["# Executors: the full-protocol HA eval of block-rearrange on dSLATE entities", "",
             "Written by `benchmarks/bench_executors.py` (its docstring says what each run is). "
             "Throughput: episodes per wall second of the whole `ha eval` command.", "",
             f"{report['machine']}; {report['episodes']} episodes x {report['seeds']} seeds x 4 "
             f"counts per run, units of {report.get('unit_episodes') or 'the default'}"
             f" episodes; Ray nodes started with "
             f"{' '.join(report.get('ray_start_extra') or []) or 'no extra flags'}; commit "
             f"{report['provenance']['git_commit']}.", "",
             f"Each run's best of {report['repeats']} interleaved passes (all passes below); "
             "the load average, sampled every 5 s during the run, counts this run's own "
             "workers too (about one per worker): the rest is other jobs on the machine.", "",
             "| run | executor | workers | wall s | episodes/s | x process-1 | x process-2 | "
             "load during |", "|---|---|---|---|---|---|---|---|"]
    for r in best.values():
        rate = r["episodes_per_s"]
        ratio = [f"{rate / ref['episodes_per_s']:.2f}" if ref else "–" for ref in (one, pool)]
        lines.append(f"| {r['run']} | {r['executor']} | {r['workers']} | {r['wall_s']} | "
                     f"{rate:.2f} | {ratio[0]} | {ratio[1]} | {r['load_during']} |")
    lines += ["", "All passes, in the order they ran: " + "; ".join(
        f"{r['run']} {r['episodes_per_s']:.2f}/s (load {r['load_during']})"
        for r in report["runs"]) + "."]
    lines += ["", f"Rows identical across runs (provenance aside): {report['rows_identical']}; "
                  f"means {report['runs'][0]['means']}.", ""]
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=doc_summary(__doc__))
    p.add_argument("--runs", nargs="+", choices=RUNS, default=list(RUNS))
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--ray-start-extra", nargs="*", default=[],
                   help="more flags for each `ray start`, e.g. --include-log-monitor=false")
    p.add_argument("--unit-episodes", type=int, default=None,
                   help="ha eval's --unit-episodes for every run (default: ha eval's own)")
    p.add_argument("--repeats", type=int, default=1,
                   help="passes over the runs, interleaved (the table shows each run's best)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = p.parse_args()
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", MUJOCO_GL="egl")
    env.pop("RAY_ADDRESS", None)
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-exec-") as tmp:
        out = Path(tmp)
        for npass in range(args.repeats):
            for name in args.runs:
                if npass and name.startswith("submitit"):
                    continue  # its rows, not its speed, are the point: once
                if name.startswith("ray"):
                    with RayCluster(Path("/tmp") / f"rayb-{os.getpid()}",
                                    args.ray_start_extra) as address:
                        results.append(_eval(name, args, out, env | {"RAY_ADDRESS": address}))
                else:
                    results.append(_eval(name, args, out, env))
    same = all(r["rows"] == results[0]["rows"] for r in results)
    report = {"machine": f"{platform.machine()} {os.cpu_count()} cpus",
              "provenance": provenance(), "episodes": args.episodes, "seeds": args.seeds,
              "unit_episodes": args.unit_episodes, "ray_start_extra": args.ray_start_extra,
              "repeats": args.repeats, "rows_identical": same,
              "runs": [{k: v for k, v in r.items() if k != "rows"} for r in results]}
    path = Path(args.out) / "executors.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, report)
    atomic_write_text(path.with_suffix(".md"), _markdown(report))
    print(f"wrote {path} and {path.with_suffix('.md')}; rows identical: {same}")


if __name__ == "__main__":
    main()
