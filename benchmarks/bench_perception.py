"""Benchmark dSLATE (run by hand): training throughput, inference latency, FG-ARI vs wall-clock.

    .venv/bin/python benchmarks/bench_perception.py [--run RUN_DIR] [--threads 1] [--steps 8]

* training images/s (forward + backward + Adam over 5-frame videos) for the ``cpu`` and
  ``paper`` configs;
* inference latency of ``Perception.encode`` for 1 image and for a batch of 2 (current + goal)
  at 64x64 with 8 slots and 7 iterations (the buffer/planner setting), p50 and p90;
* FG-ARI (4 objects, and 7 objects with 8 slots), isolate and identity accuracy against
  training wall-clock minutes, read from the run's ``metrics.csv`` (default: the checkpoint
  shipped for block-rearrange).

Prints a table and writes ``benchmarks/results/perception-<UTC date>.json`` and ``.md``.
"""
from __future__ import annotations

import argparse
import csv
import json
import platform
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from ha_perception.api import Perception, default_checkpoint
from ha_perception.config import named_config
from ha_perception.model import DSlate

RESULTS = Path(__file__).resolve().parent / "results"


def train_throughput(name: str, steps: int, batch: int | None) -> dict:
    model_cfg, train_cfg = named_config(name, "block-rearrange")
    b = batch or train_cfg["batch_size"]
    model = DSlate(model_cfg)
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    gen = torch.Generator().manual_seed(0)
    images = torch.randint(0, 256, (b, 5, 64, 64, 3), dtype=torch.uint8, generator=gen)
    actions = torch.randn(b, 4, 6, generator=gen)
    times = []
    for step in range(steps + 1):  # the first step warms up the allocator
        t0 = time.perf_counter()
        loss = model.losses(images, actions, step, train_cfg["pred_weight"], train_cfg["consistency_weight"])
        opt.zero_grad()
        loss["total"].backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    per_step = float(np.median(times[1:]))
    return {"config": name, "videos_per_step": b, "images_per_step": b * 5, "seconds_per_step": per_step,
            "images_per_second": b * 5 / per_step,
            "parameters_millions": sum(p.numel() for p in model.parameters()) / 1e6}


def latency(perception: Perception, label: str, batch: int, repeats: int) -> dict:
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (batch, 64, 64, 3), dtype=np.uint8)
    for _ in range(5):
        perception.encode(images, num_slots=8, iterations=7)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        perception.encode(images, num_slots=8, iterations=7)
        times.append(1e3 * (time.perf_counter() - t0))
    return {"model": label, "batch": batch, "slots": 8, "iterations": 7,
            "p50_ms": float(np.percentile(times, 50)), "p90_ms": float(np.percentile(times, 90))}


def curve(run_dir: Path) -> list[dict]:
    path = run_dir / "metrics.csv"
    if not path.is_file():
        return []
    keep = ("step", "minutes", "fg_ari", "gen_fg_ari", "isolate", "identity")
    with path.open(newline="") as f:
        return [{k: r.get(k, "") for k in keep} for r in csv.DictReader(f)]


def _perceptions(run_dir: Path) -> list[tuple[str, Perception]]:
    out = []
    try:
        out.append((f"trained ({run_dir.name})", Perception.from_checkpoint(run_dir)))
    except ValueError as exc:
        print(f"note: {exc}; timing untrained models only")
    for name in ("cpu", "paper"):
        out.append((f"{name} (untrained)", Perception(DSlate(named_config(name, "block-rearrange")[0]))))
    return out


def markdown(results: dict) -> str:
    lines = [f"# dSLATE benchmark, {results['date']}", "", f"Machine: {results['machine']}; "
             f"torch threads: {results['threads']}", "", "## Training throughput", "",
             "| config | videos/step | s/step | images/s | params (M) |", "|---|---|---|---|---|"]
    lines += [f"| {r['config']} | {r['videos_per_step']} | {r['seconds_per_step']:.3f} | "
              f"{r['images_per_second']:.1f} | {r['parameters_millions']:.2f} |" for r in results["train"]]
    lines += ["", "## Inference latency (64x64, 8 slots, 7 iterations)", "",
              "| model | batch | p50 ms | p90 ms |", "|---|---|---|---|"]
    lines += [f"| {r['model']} | {r['batch']} | {r['p50_ms']:.2f} | {r['p90_ms']:.2f} |"
              for r in results["latency"]]
    lines += ["", f"## Held-out metrics vs wall-clock ({results['run']})", "",
              "| step | minutes | FG-ARI (4) | FG-ARI (7, 8 slots) | isolate | identity |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['step']} | {r['minutes']} | {r['fg_ari']} | {r['gen_fg_ari']} | {r['isolate']} | "
              f"{r['identity']} |" for r in results["curve"]]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=default_checkpoint("block-rearrange"))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=8, help="timed training steps per config")
    parser.add_argument("--repeats", type=int, default=200, help="timed inference calls")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "threads": args.threads,
               "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}",
               "run": str(args.run)}
    results["train"] = [train_throughput("cpu", args.steps, None),
                        train_throughput("paper", max(2, args.steps // 4), None)]
    with torch.inference_mode():
        results["latency"] = [latency(p, label, b, args.repeats if "paper" not in label else args.repeats // 4)
                              for label, p in _perceptions(args.run) for b in (1, 2)]
    results["curve"] = curve(args.run)
    text = markdown(results)
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = RESULTS / f"perception-{datetime.now(timezone.utc).strftime('%Y%m%d')}"
    stem.with_suffix(".json").write_text(json.dumps(results, indent=2) + "\n")
    stem.with_suffix(".md").write_text(text)
    print(f"wrote {stem}.json and {stem}.md")


if __name__ == "__main__":
    main()
