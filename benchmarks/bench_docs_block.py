"""The real-ROS block of docs/ROS.md, run as written with the real ``ros2`` CLI, scored over many
episodes: for each object count, ``ros2 run`` starts the sim bridge (``-p objects:=N``), a plain
perception and the planner in auto mode; then, episode after episode, ``ros2 service call
/ha/reset`` and ``ros2 topic echo`` of the latched status until the episode ends.

Needs a ros2cli install (ros2cli is not on PyPI; docs/ROS.md, "The ros2 CLI next to the pip-only
venv") and a colcon build of ``ros2_ws/``::

    .venv/bin/python benchmarks/bench_docs_block.py --ros2cli /opt/ros2cli \\
        --install ros2_ws/install --objects 4 5 7 --episodes 20

Writes ``OUT/docs-block-ros2cli.json`` and ``.md`` (default ``benchmarks/results``): per count,
the share of episodes solved and the mean fractional success.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from tqdm import tqdm

from ha_msgs_py.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]


def _env(ros2cli: Path, install: Path) -> dict:
    """The environment `source ros2cli/bin/activate; source install/setup.bash` gives, with the
    wheels' message packages on the ament path (docs/ROS.md)."""
    script = (f"source {ros2cli}/bin/activate && source {install}/setup.bash && "
              f"export AMENT_PREFIX_PATH=$AMENT_PREFIX_PATH:{ros2cli} && env -0")
    out = subprocess.run(["bash", "-c", script], capture_output=True, check=True).stdout
    env = dict(item.split("=", 1) for item in out.decode().split("\0") if "=" in item)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def _ros2(env: dict, *args: str, timeout: float = 60.0) -> str:
    done = subprocess.run(["ros2", *args], env=env, capture_output=True, text=True,
                          timeout=timeout)
    return done.stdout


def _status(env: dict) -> tuple[int, bool, float | None]:
    """(episode, done, fractional success) of the latched status, read with ros2 topic echo."""
    text = _ros2(env, "topic", "echo", "--once", "--qos-reliability", "reliable",
                 "--qos-durability", "transient_local", "/ha/episode/status")
    values = dict(re.findall(r"- key: (\w+)\n\s+value: '?([^'\n]*)'?", text))
    if "episode" not in values:
        return -1, False, None
    done = values.get("terminated") == "true" or values.get("truncated") == "true"
    fs = values.get("fractional_success")
    return int(values["episode"]), done, None if fs in (None, "") else float(fs)


def run_count(env: dict, objects: int, episodes: int, log_dir: Path) -> list[float]:
    log_dir.mkdir(parents=True, exist_ok=True)
    commands = [["ros2", "run", "ha_sim_bridge", "sim_bridge", "--ros-args", "-p",
                 f"objects:={objects}"],
                ["ros2", "run", "ha_perception", "perception"],
                ["ros2", "run", "ha_planner", "planner", "--ros-args", "-p", "mode:=auto"]]
    procs = [subprocess.Popen(c, env=env, stdout=(log_dir / f"{c[3]}.log").open("w"),
                              stderr=subprocess.STDOUT, start_new_session=True)
             for c in commands]
    scores = []
    try:
        for _ in tqdm(range(episodes), desc=f"{objects} objects", unit="ep"):
            reply = _ros2(env, "service", "call", "/ha/reset", "std_srvs/srv/Trigger",
                          timeout=120)
            found = re.search(r'"episode": (\d+)', reply)
            episode = int(found.group(1)) if found else None
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                ep, done, fs = _status(env)
                if done and (episode is None or ep == episode):
                    scores.append(fs if fs is not None else 0.0)
                    break
            else:
                scores.append(0.0)  # the episode never ended: a failure
    finally:
        for p in procs:  # ros2 run forwards no signals: signal each node's process group
            os.killpg(p.pid, signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
    return scores


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ros2cli", type=Path, required=True, help="venv with the real ros2cli")
    ap.add_argument("--install", type=Path, required=True, help="colcon install dir of ros2_ws")
    ap.add_argument("--objects", type=int, nargs="+", default=[4, 5, 7])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--logs", type=Path, default=Path("out/docs-block"),
                    help="the nodes' logs, one folder per count")
    args = ap.parse_args(argv)
    env = _env(args.ros2cli.resolve(), args.install.resolve())
    rows = []
    for n in args.objects:
        scores = run_count(env, n, args.episodes, args.logs / f"{n}-objects")
        rows.append({"objects": n, "episodes": len(scores),
                     "solved": round(sum(s == 1.0 for s in scores) / len(scores), 4),
                     "fractional_success": round(sum(scores) / len(scores), 4)})
        print(rows[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    version = subprocess.run([str(args.ros2cli / "bin" / "python"), "-c", "import importlib."
                              "metadata as m; print(m.version('ros2cli'))"],
                             capture_output=True, text=True).stdout.strip()
    # machine paths stay out of the results file: the two folders are named by their role
    argv = [{str(args.ros2cli): "ROS2CLI_VENV", str(args.install): "INSTALL"}.get(a, a)
            for a in (sys.argv if argv is None else ["bench_docs_block.py", *argv])]
    (args.out / "docs-block-ros2cli.json").write_text(json.dumps(
        {"rows": rows, "ros2cli": version, "provenance": provenance(argv)}, indent=2) + "\n")
    lines = ["# The docs' real-ROS block with the real ros2 CLI", "",
             "docs/ROS.md's block as written (`ros2 run` of the three nodes, a plain perception, "
             "`ros2 service call /ha/reset`, `ros2 topic echo` of the status), block-rearrange "
             f"on the shipped checkpoint and graph; ros2cli {version}.", "",
             "| objects | episodes | solved | fractional success |", "|---|---|---|---|"]
    lines += [f"| {r['objects']} | {r['episodes']} | {r['solved']:.2f} | "
              f"{r['fractional_success']:.3f} |" for r in rows]
    (args.out / "docs-block-ros2cli.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
