"""Learned entities against their targets, and what each design choice did (run by hand).

    .venv/bin/python benchmarks/bench_entities.py --env block-rearrange [--checkpoint DIR] \\
        [--ablation "LABEL=RUN_DIR" ...] [--tasks 100] [--videos 200] [--objects 4 7 10] [--reuse]

For the checkpoint (default: the one shipped for the env), on held-out data the model never saw
(ground truth used for scoring only), with K = objects + 1 at each of ``--objects`` (default 4, 7
and 10; every checkpoint was trained on 4):

* FG-ARI (pixels), isolate accuracy (Alg. 1, attn state) and align accuracy on test videos:
  ``data/<env>-<n>-test``, generated with ``--seed 2`` (training used seed 0, the curves in
  metrics.csv and every selection the ``-val`` sets of seed 1; ``ha data generate --env <env>
  --episodes 200 --objects <n> --seed 2 --out data/<env>-<n>-test``)
  (``ha_perception.training.evaluate.evaluate``, through ``Perception.encode``; align between
  the first and last frame, on the objects that moved);
* align accuracy and FG-ARI on evaluation tasks: the current and goal image of ``--tasks`` env
  resets (``evaluate.align_on_tasks``), which is what Alg. 2 meets;
* inference latency of current + goal at 8 slots (p50, p90).

For every ``--ablation LABEL=RUN_DIR``: the held-out metrics its ``metrics.csv`` logged nearest
to 20 and to 60 training minutes, and the align of its last checkpoint on the evaluation tasks.
``--rescore LABEL=MINUTES=CHECKPOINT`` scores a checkpoint whose metrics.csv predates these
metrics (an earlier filter) the same way, on the first 64 videos of the ``-val`` sets, as a row at
its training minutes. Writes ``benchmarks/results/entities-<env>.json`` and ``.md``.

``--reuse`` keeps what the existing ``entities-<env>.json`` holds (object counts, ablation,
latency; same checkpoint only) and measures only the object counts it lacks; every row records
the date it was measured, and rerunning without ``--reuse`` (same seeds) measures all again.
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

from ha_msgs_py.fields import doc_summary
from ha_msgs_py.files import write_json
from ha_msgs_py.provenance import provenance
from ha_perception.api import Perception, default_checkpoint
from ha_perception.training.evaluate import align_on_tasks, evaluate
from ha_perception.training.videos import EVAL_KEYS, load_videos

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"
#: issue targets (FG-ARI, isolate, align) at 4 / 7 objects
TARGETS = {"block-rearrange": ((0.95, 0.90), (0.98, 0.95), (0.95, 0.90)),
           "block-stack": ((0.90, 0.85), (0.95, 0.90), (0.90, 0.85)),
           "tabletop-rearrange": ((0.85, 0.80), (0.90, 0.85), (0.85, 0.80)),
           "tabletop-rearrange-continuous": ((0.85, 0.80), (0.90, 0.85), (0.85, 0.80))}
#: issue #26's target at 10 objects (trained on 4): FG-ARI only, on every env
FG_ARI_10 = 0.90


def _now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


def _rel(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def held_out(perception: Perception, env: str, videos: int, tasks: int,
             objects=(4, 7, 10)) -> dict:
    out = {}
    for n in objects:
        data = ROOT / "data" / f"{env}-{n}-test"  # seed 2: never used to train or select
        row = {}
        if (data / "meta.json").is_file():
            m = evaluate(perception, load_videos(data, EVAL_KEYS, 0, videos), seed=0)
            row.update({f"video_{k}": m[k]
                        for k in ("fg_ari", "fg_ari_tok", "isolate", "isolate_s", "align")})
        t = align_on_tasks(perception, env, n, tasks, seed=0)
        row.update(task_align=t["align"], task_fg_ari=t["fg_ari"], date=_now())
        out[str(n)] = row
    return out


def reusable(path: Path, checkpoint: str) -> dict:
    """The earlier results of ``path`` for ``--reuse`` (each held-out row dated), or {} when
    there are none or they scored another checkpoint."""
    if not path.is_file():
        return {}
    old = json.loads(path.read_text())
    if old.get("checkpoint") != checkpoint:
        return {}
    for row in old.get("held_out", {}).values():
        row.setdefault("date", old["date"])
    return old


def latency(perception: Perception, env: str, repeats: int = 200) -> dict:
    from ha_sim_bridge.envs import make_env

    e = make_env(env, num_objects=7)
    obs, _ = e.reset(seed=0)
    e.close()
    pair = np.stack([obs["image"], obs["goal"]])
    for _ in range(10):
        perception.encode(pair, num_slots=8)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        perception.encode(pair, num_slots=8)
        times.append(1e3 * (time.perf_counter() - t0))
    return {"p50_ms": float(np.percentile(times, 50)), "p90_ms": float(np.percentile(times, 90)),
            "threads": torch.get_num_threads()}


def at_minutes(run: Path, minutes: float) -> dict:
    """The metrics.csv row whose training minutes are nearest to ``minutes`` ({} if the run is
    shorter)."""
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    rows = [r for r in rows if r.get("minutes")]
    if not rows or float(rows[-1]["minutes"]) < minutes - 5:
        return {}
    best = min(rows, key=lambda r: abs(float(r["minutes"]) - minutes))
    keys = ("step", "minutes", "fg_ari", "gen_fg_ari", "isolate", "gen_isolate", "align",
            "gen_align")
    return {k: best.get(k, "") for k in keys}


def rescore(perception: Perception, env: str, minutes: float) -> dict:
    """Held-out metrics of a checkpoint as training logs them (64 ``-val`` videos, seed 0)."""
    row = {"step": "", "minutes": minutes}
    for n, prefix in ((4, ""), (7, "gen_")):
        m = evaluate(perception, load_videos(ROOT / "data" / f"{env}-{n}-val", EVAL_KEYS, 0, 64),
                     seed=0)
        row.update({prefix + k: m[k] for k in ("fg_ari", "isolate", "align")})
    return row


def task_align(perception: Perception, env: str, tasks: int) -> dict:
    """Align of a checkpoint on the evaluation tasks (as in the headline table)."""
    return {str(n): align_on_tasks(perception, env, n, tasks, seed=0)["align"] for n in (4, 7)}


def _f(v) -> str:
    try:
        return f"{float(v):.3f}"
    except (TypeError, ValueError):
        return "–"


def _targets(env: str, counts: list[str]) -> list[str]:
    """Each metric row's target cell: 4 / 7 (and 10, FG-ARI only) where ``counts`` has them."""
    fg, iso, al = TARGETS[env]
    at = {"4": 0, "7": 1}
    cells = []
    for pair, ten in ((fg, FG_ARI_10), (iso, None), (al, None)):
        parts = [str(pair[at[n]]) if n in at else ("–" if ten is None else str(ten))
                 for n in counts if n in at or n == "10"]
        cells.append(" / ".join(parts))
    return cells


def markdown(r: dict) -> str:
    env, h = r["env"], r["held_out"]
    counts = sorted(h, key=int)
    shown = [n for n in counts if n in ("4", "7", "10")]
    tf, ti, ta = _targets(env, counts)
    dates: dict[str, list[str]] = {}
    for n in counts:
        dates.setdefault(h[n].get("date", r["date"]), []).append(n)

    def line(label: str, key: str, target: str = "") -> str:
        return (f"| {label} | " + " | ".join(_f(h[n].get(key)) for n in counts)
                + (f" | {target} |" if target else " | |"))

    lines = [f"# Learned entities, {env} ({r['date']})", "",
             f"Checkpoint `{r['checkpoint']}`; {r['machine']}. Held-out data only; ground truth "
             "scores, never trains. K = objects + 1; trained on 4 objects.", "",
             "| metric | " + " | ".join(f"{n} objects" for n in counts)
             + f" | target {' / '.join(shown)} |", "|---|" + "---|" * (len(counts) + 1),
             line("FG-ARI (held-out videos, pixels)", "video_fg_ari", tf),
             line("isolate (held-out videos, attn)", "video_isolate", ti),
             line("align (evaluation tasks: current vs goal)", "task_align", ta),
             line("align (held-out videos, moved objects)", "video_align"),
             line("FG-ARI (evaluation tasks)", "task_fg_ari"), "",
             "Measured: " + "; ".join(f"{', '.join(ns)} objects {d}"
                                      for d, ns in dates.items()) + ".",
             "", f"Inference, current + goal at 8 slots: p50 {r['latency']['p50_ms']:.2f} ms, "
             f"p90 {r['latency']['p90_ms']:.2f} ms ({r['latency']['threads']} torch thread(s)).",
             ""]
    if r["ablation"]:
        lines += ["## Ablation (4 / 7 objects)", "",
                  "FG-ARI, isolate and video align: the held-out metrics each run logged during "
                  "training "
                  "(64 videos of the seed-1 `-val` sets) nearest to 20 and to 60 minutes. Task "
                  "align: the "
                  "run's last checkpoint on the evaluation tasks of the table above.", "",
                  "| variant | minutes | FG-ARI | isolate | video align | task align |",
                  "|---|---|---|---|---|---|"]
        for label, at in r["ablation"].items():
            shown = [m for m in ("20", "60")
                     if at.get(m) and not (m == "60" and at[m] == at.get("20"))]
            for m in shown:
                row, ta = at[m], at.get("task_align") or {}
                last = m == shown[-1] and ta
                lines.append(f"| {label} | {_f(row['minutes'])} | {_f(row['fg_ari'])} / "
                             f"{_f(row['gen_fg_ari'])} | "
                             f"{_f(row['isolate'])} / {_f(row['gen_isolate'])} | "
                             f"{_f(row['align'])} / {_f(row['gen_align'])} | "
                             + (f"{_f(ta['4'])} / {_f(ta['7'])} |" if last else "|"))
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("--env", required=True, choices=sorted(TARGETS))
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--ablation", action="append", default=[], metavar="LABEL=RUN_DIR")
    parser.add_argument("--rescore", action="append", default=[],
                        metavar="LABEL=MINUTES=CHECKPOINT")
    parser.add_argument("--tasks", type=int, default=100)
    parser.add_argument("--videos", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--objects", type=int, nargs="+", default=[4, 7, 10],
                        help="object counts to score, K = objects + 1 (default: 4 7 10)")
    parser.add_argument("--reuse", action="store_true",
                        help="keep the existing entities-<env>.json's object counts, latency and "
                             "ablation (same checkpoint) and measure only the counts it lacks")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    path = args.checkpoint or default_checkpoint(args.env)
    perception = Perception.from_checkpoint(path, "cpu")
    r = {"env": args.env, "date": _now(),
         "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
                    f"{args.threads} thread(s)", "checkpoint": _rel(path)}
    old = reusable(RESULTS / f"entities-{args.env}.json", r["checkpoint"]) if args.reuse else {}
    kept = {n: row for n, row in old.get("held_out", {}).items() if int(n) in args.objects}
    todo = [n for n in args.objects if str(n) not in kept]
    r["held_out"] = dict(sorted({**kept, **held_out(perception, args.env, args.videos,
                                                    args.tasks, todo)}.items(),
                                key=lambda kv: int(kv[0])))
    r["latency"] = old.get("latency") or latency(perception, args.env)
    r["ablation"] = {} if args.ablation or args.rescore else old.get("ablation", {})
    for item in args.rescore:
        # a label may hold "=", a path and minutes do not
        label, minutes, ckpt_dir = item.rsplit("=", 2)
        scored = Perception.from_checkpoint(Path(ckpt_dir), "cpu")
        r["ablation"][label] = {"60": rescore(scored, args.env, float(minutes)),
                                "run": _rel(Path(ckpt_dir)),
                                "task_align": task_align(scored, args.env, args.tasks)}
    for item in args.ablation:
        label, _, run = item.rpartition("=")
        run = Path(run)
        ta = (task_align(Perception.from_checkpoint(run, "cpu"), args.env, args.tasks)
              if (run / "model.pt").is_file() else {})
        r["ablation"][label] = {"20": at_minutes(run, 20.0), "60": at_minutes(run, 60.0),
                                "run": _rel(run), "task_align": ta}
    text = markdown(r)
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    r["provenance"] = provenance()
    write_json(RESULTS / f"entities-{args.env}.json", r)  # a NaN refused, not written
    (RESULTS / f"entities-{args.env}.md").write_text(text)


if __name__ == "__main__":
    main()
