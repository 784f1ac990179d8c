#!/usr/bin/env python3
"""Benchmark the current + goal encode that control pays per step (run by hand): p50 / p90 per
env and slot count, for the plain loop, the inference path and the compiled inference path.

    .venv/bin/python benchmarks/bench_encode.py [--envs block-rearrange ...] [--slots 8 11] \
        [--repeats 200] [--no-compile] [--out benchmarks/results]

Per env, the shipped checkpoint encodes a task's current and goal images (K - 1 objects, reset
seed 0) in one call with K slots and the checkpoint's inference iterations (7; tabletop 4), on 1
torch thread:

* ``plain``: the model's encode with the training arithmetic, without autograd (the
  refinement's ``train`` path, default conv layout);
* ``infer``: ``Perception.encode`` (its eager encoder: the refinement's ``infer`` path,
  ``ha_perception/spatial/infer.py``, and channels-last convs), what the node, ``ha eval`` and
  the held-out metrics run;
* ``compiled``: ``Perception.from_checkpoint(..., compile=True)`` (its compiled encoder: the
  ``fixed`` path through ``torch.compile``; its compile time per shape is reported apart, and a
  later row whose shapes an earlier one compiled reuses its graphs).

The modes of every env and K run interleaved call by call (plain, infer, compiled, then the next
env or K, ...), so that the machine's drift (on the shared VM its speed moves by up to 1.6x
within minutes) hits them all alike; the largest difference of their entities from the plain
loop's is reported too. Writes ``<out>/encode-<UTC date>.json`` and ``.md``.
"""
from __future__ import annotations

import argparse
import functools
import platform
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ha_msgs_py.fields import doc_summary
from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance
from ha_perception.api import Perception, default_checkpoint

ENVS = ("block-rearrange", "block-stack", "tabletop-rearrange")


def _pair(env: str, objects: int) -> np.ndarray:
    from ha_sim_bridge.envs import make_env

    e = make_env(env, num_objects=objects)
    obs, _ = e.reset(seed=0)
    e.close()
    return np.stack([obs["image"], obs["goal"]])


def _plain(perception: Perception, pair: np.ndarray, k: int) -> np.ndarray:
    with torch.no_grad():
        out = perception.model.encode(torch.from_numpy(pair[:, None]), None, k,
                                      perception.model.cfg.infer_iterations)
    return out["slots"][:, 0].numpy()


@functools.cache
def _perception(env: str, compile: bool = False) -> Perception:
    """The env's shipped checkpoint, loaded once per env and mode for all its rows."""
    return Perception.from_checkpoint(default_checkpoint(env), device="cpu", compile=compile)


def setup(env: str, slots: int, compile: bool) -> tuple[dict, dict]:
    """One env and K: its row (entity differences from the plain loop, compile time) and its
    modes' encode calls."""
    perception = _perception(env)
    pair = _pair(env, slots - 1)
    modes = {"plain": lambda: _plain(perception, pair, slots),
             "infer": lambda: perception.encode(pair, num_slots=slots)}
    row: dict = {"env": env, "slots": slots, "objects": slots - 1}
    if compile:
        t0 = time.perf_counter()
        fast = _perception(env, compile=True)
        fast.encode(pair, num_slots=slots)
        row["compile_s"] = round(time.perf_counter() - t0, 1)
        modes["compiled"] = lambda: fast.encode(pair, num_slots=slots)
    plain = modes["plain"]()
    row["max_entity_diff"] = {}
    dz = perception.model.cfg.slots.z_dim  # the slot vector; identity features follow it in z
    for name in modes:
        if name != "plain":
            ent = modes[name]()
            row["max_entity_diff"][name] = float(np.abs(np.concatenate([ent.z[..., :dz], ent.s],
                                                                       -1) - plain).max())
    return row, modes


def bench(rows: list[tuple[dict, dict]], repeats: int) -> None:
    """Time every row's modes call by call, all rows interleaved, and add their p50 / p90 (ms)
    to the rows."""
    times = [{name: [] for name in modes} for _, modes in rows]
    for _ in range(10):  # warm-up
        for _, modes in rows:
            for fn in modes.values():
                fn()
    for _ in tqdm(range(repeats), desc="encode", unit="round"):
        for (_, modes), row_times in zip(rows, times):
            for name, fn in modes.items():
                t0 = time.perf_counter()
                fn()
                row_times[name].append(1e3 * (time.perf_counter() - t0))
    for (row, _), row_times in zip(rows, times):
        row["ms"] = {name: {"p50": float(np.percentile(v, 50)),
                            "p90": float(np.percentile(v, 90))}
                     for name, v in row_times.items()}


def markdown(result: dict) -> str:
    modes = list(result["rows"][0]["ms"])
    lines = [f"# Current + goal encode, {result['date']}", "",
             f"Machine: {result['machine']}. {result['command']}", "",
             "| env | K | " + " | ".join(f"{m} p50 / p90 (ms)" for m in modes)
             + " | max entity diff from plain | compile (s) |",
             "|---|---|" + "---|" * len(modes) + "---|---|"]
    for r in result["rows"]:
        cells = " | ".join(f"{r['ms'][m]['p50']:.2f} / {r['ms'][m]['p90']:.2f}" for m in modes)
        diffs = ", ".join(f"{k} {v:.1e}" for k, v in r["max_entity_diff"].items())
        lines.append(f"| {r['env']} | {r['slots']} | {cells} | {diffs} | "
                     f"{r.get('compile_s', '–')} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=doc_summary(__doc__))
    p.add_argument("--envs", nargs="+", default=list(ENVS), choices=ENVS)
    p.add_argument("--slots", type=int, nargs="+", default=[8, 11])
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--no-compile", dest="compile", action="store_false",
                   help="leave out the compiled mode (its compile takes tens of seconds a shape)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = p.parse_args()
    torch.set_num_threads(1)
    now = datetime.now(timezone.utc)
    result = {"date": now.strftime("%Y-%m-%d %H:%M UTC"),
              "machine": f"{platform.machine()}, torch {torch.__version__}, 1 torch thread",
              "command": "`benchmarks/bench_encode.py " + " ".join(
                  [f"--envs {' '.join(args.envs)}", f"--slots {' '.join(map(str, args.slots))}",
                   f"--repeats {args.repeats}"] + ([] if args.compile else ["--no-compile"]))
              + "`", "rows": []}
    rows = [setup(env, k, args.compile) for env in args.envs for k in args.slots]
    bench(rows, args.repeats)
    for row, _ in rows:
        print(row["env"], row["slots"], {m: f"{v['p50']:.2f}" for m, v in row["ms"].items()})
        result["rows"].append(row)
    result["provenance"] = provenance()
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / f"encode-{now.strftime('%Y%m%d')}"
    write_json(stem.with_suffix(".json"), result)
    stem.with_suffix(".md").write_text(markdown(result))
    print(f"results: {stem}.json, {stem}.md")


if __name__ == "__main__":
    main()
