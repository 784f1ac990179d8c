"""Benchmark dSLATE (run by hand): training throughput, inference latency, FG-ARI vs wall-clock.

    .venv/bin/python benchmarks/bench_perception.py [--run RUN_DIR] [--threads 1] [--steps 8] \
        [--devices cpu,cuda]

Per device (the CPU always; CUDA where there is a GPU, named by its card):

* training images/s (forward + backward + Adam over 5-frame videos) for the ``cpu`` and
  ``paper`` configs (bf16 autocast on CUDA, the trainer's default);
* inference latency of ``Perception.encode`` for 1 image and for a batch of 2 (current + goal)
  at 64x64 with 8 slots and 7 iterations (the buffer/planner setting), p50 and p90;

and, once:

* how fast the in-memory loader assembles batches (images/s), against which a training step's
  throughput can be read;
* FG-ARI (4 objects, and 7 objects with 8 slots), isolate and align accuracy against training
  wall-clock minutes, read from the run's ``metrics.csv`` (default: the checkpoint shipped for
  block-rearrange).

Prints a table and writes ``benchmarks/results/perception-<UTC date>.json`` and ``.md``.
"""
from __future__ import annotations

import argparse
import csv
import platform
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from ha_msgs_py.fields import doc_summary
from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance
from ha_perception.api import Perception, default_checkpoint
from ha_perception.config import SpatialSlotsConfig, named_config
from ha_perception.core.slot_filter import LossWeights
from ha_perception.device import autocast_dtype, resolve_device
from ha_perception.model import build_model

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{device} ({torch.cuda.get_device_name(device)})"
    return f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


def train_throughput(name: str, steps: int, batch: int | None, device: torch.device) -> dict:
    model_cfg, train_cfg = named_config(name, "block-rearrange")
    b = batch or train_cfg["batch_size"]
    model = build_model(model_cfg).to(device)
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    gen = torch.Generator().manual_seed(0)
    images = torch.randint(0, 256, (b, 5, 64, 64, 3), dtype=torch.uint8, generator=gen)
    # spatial slots: a background and objects on it, so that the seeds find blobs
    if isinstance(model_cfg, SpatialSlotsConfig):
        images[:] = 40
        images[:, :, 10:20, 10:20] = 200
        images[:, :, 40:50, 30:40, 0] = 250
        model.set_background(torch.full((4, 64, 64, 3), 40, dtype=torch.uint8))
    images, actions = images.to(device), torch.randn(b, 4, 6, generator=gen).to(device)
    dtype = autocast_dtype("auto", device)
    weights = LossWeights(pred=train_cfg["pred_weight"],
                          consistency=train_cfg["consistency_weight"],
                          identity=train_cfg.get("identity_weight", 0.0))
    times = []
    for step in range(steps + 1):  # the first step warms up the allocator
        _sync(device)
        t0 = time.perf_counter()
        with torch.autocast(device.type, dtype=dtype or torch.float32, enabled=dtype is not None):
            loss = model.losses(images, actions, step, weights=weights)
        opt.zero_grad()
        loss["total"].backward()
        opt.step()
        _sync(device)
        times.append(time.perf_counter() - t0)
    per_step = float(np.median(times[1:]))
    return {"config": name, "device": device_name(device), "precision": str(dtype or "fp32"),
            "videos_per_step": b, "images_per_step": b * 5, "seconds_per_step": per_step,
            "images_per_second": b * 5 / per_step,
            "parameters_millions": sum(p.numel() for p in model.parameters()) / 1e6}


def loader_throughput(data: Path, batch: int = 32, repeats: int = 200) -> dict:
    """Batch assembly from the in-memory VideoSet, as the trainer does it (index + from_numpy)."""
    from ha_perception.training.videos import load_videos

    if not (data / "meta.json").is_file():
        return {}
    videos = load_videos(data, stop=1000)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(repeats):
        b = videos.batch(rng.integers(0, len(videos), batch))
        torch.from_numpy(b["images"]), torch.from_numpy(b["actions"])
    dt = (time.perf_counter() - t0) / repeats
    return {"data": _rel(data), "videos_per_batch": batch, "ms_per_batch": 1e3 * dt,
            "images_per_second": batch * videos.arrays["images"].shape[1] / dt}


def _rel(path: Path) -> str:
    """A path as committed results write it: relative to the repository root where it lies
    inside."""
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def latency(perception: Perception, label: str, batch: int, repeats: int) -> dict:
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (batch, 64, 64, 3), dtype=np.uint8)
    images[:, 10:20, 10:20] = 220  # an object on the image, for the spatial seeds
    for _ in range(5):
        perception.encode(images, num_slots=8, iterations=7)
    times = []
    for _ in range(repeats):
        _sync(perception.device)
        t0 = time.perf_counter()
        # returns numpy: includes the copy back
        perception.encode(images, num_slots=8, iterations=7)
        times.append(1e3 * (time.perf_counter() - t0))
    return {"model": label, "device": device_name(perception.device), "batch": batch, "slots": 8,
            "iterations": 7, "p50_ms": float(np.percentile(times, 50)),
            "p90_ms": float(np.percentile(times, 90))}


def curve(run_dir: Path) -> list[dict]:
    path = run_dir / "metrics.csv"
    if not path.is_file():
        return []
    keep = ("step", "minutes", "fg_ari", "gen_fg_ari", "isolate", "gen_isolate", "align",
            "gen_align")
    with path.open(newline="") as f:
        return [{k: r.get(k, "") for k in keep} for r in csv.DictReader(f)]


def _perceptions(run_dir: Path, device: torch.device) -> list[tuple[str, Perception]]:
    out = []
    try:
        out.append((f"trained ({run_dir.name})", Perception.from_checkpoint(run_dir, str(device))))
    except ValueError as exc:
        print(f"note: {exc}; timing untrained models only")
    for name in ("cpu", "paper"):
        untrained = build_model(named_config(name, "block-rearrange")[0])
        out.append((f"{name} (untrained)", Perception(untrained, device=str(device))))
    return out


def markdown(results: dict) -> str:
    lines = [f"# dSLATE benchmark, {results['date']}", "", f"Machine: {results['machine']}; "
             f"torch threads: {results['threads']}", "", "## Training throughput", "",
             "| config | device | precision | videos/step | s/step | images/s | params (M) |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['config']} | {r['device']} | {r['precision']} | {r['videos_per_step']} | "
              f"{r['seconds_per_step']:.3f} | {r['images_per_second']:.1f} | "
              f"{r['parameters_millions']:.2f} |"
              for r in results["train"]]
    if results.get("loader"):
        r = results["loader"]
        lines += ["", f"Batch assembly from memory ({r['data']}, {r['videos_per_batch']} videos): "
                      f"{r['ms_per_batch']:.3f} ms, {r['images_per_second']:.0f} images/s."]
    lines += ["", "## Inference latency (64x64, 8 slots, 7 iterations)", "",
              "| model | device | batch | p50 ms | p90 ms |", "|---|---|---|---|---|"]
    lines += [f"| {r['model']} | {r['device']} | {r['batch']} | {r['p50_ms']:.2f} | "
              f"{r['p90_ms']:.2f} |"
              for r in results["latency"]]
    lines += ["", f"## Held-out metrics vs wall-clock ({results['run']})", "",
              "| step | minutes | FG-ARI (4) | FG-ARI (7, 8 slots) | isolate 4 / 7 | align 4 / 7 "
              "|", "|---|---|---|---|---|---|"]
    lines += [f"| {r['step']} | {r['minutes']} | {r['fg_ari']} | {r['gen_fg_ari']} | "
              f"{r['isolate']} / "
              f"{r['gen_isolate']} | {r['align']} / {r['gen_align']} |" for r in results["curve"]]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("--run", type=Path, default=default_checkpoint("block-rearrange"))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=8, help="timed training steps per config")
    parser.add_argument("--repeats", type=int, default=200, help="timed inference calls")
    parser.add_argument("--devices", default="cpu,cuda" if torch.cuda.is_available() else "cpu",
                        help="comma-separated devices (auto | cpu | cuda | cuda:N)")
    parser.add_argument("--data", type=Path, default=ROOT / "data" / "block-rearrange-4",
                        help="dataset for the loader timing (skipped if absent)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    devices = [resolve_device(d) for d in args.devices.split(",")]
    results = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
               "threads": args.threads,
               "machine": f"{platform.processor() or platform.machine()}, torch "
                          f"{torch.__version__}",
               "run": _rel(args.run)}
    results["train"] = [train_throughput(name, args.steps if name == "cpu"
                                         else max(2, args.steps // 4), None, dev)
                        for dev in devices for name in ("cpu", "paper")]
    results["loader"] = loader_throughput(args.data)
    with torch.inference_mode():
        results["latency"] = [latency(p, label, b,
                                      args.repeats if "paper" not in label else args.repeats // 4)
                              for dev in devices for label, p in _perceptions(args.run, dev)
                              for b in (1, 2)]
    results["curve"] = curve(args.run)
    text = markdown(results)
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = RESULTS / f"perception-{datetime.now(timezone.utc).strftime('%Y%m%d')}"
    results["provenance"] = provenance()
    write_json(stem.with_suffix(".json"), results)  # a NaN refused, not written
    stem.with_suffix(".md").write_text(text)
    print(f"wrote {stem}.json and {stem}.md")


if __name__ == "__main__":
    main()
