"""The evaluation harness: the paper's protocol for any registered method (§3, Fig. 4, Tables 1-4).

For each object count, ``seeds`` x ``episodes`` episodes run; the score of a seed is the mean
fractional success of its episodes, and a row reports the mean over seeds and its standard
error (std with ddof=1 / sqrt(seeds)). Episode (objects, seed s, episode e) is reset with a seed
derived from ``(config.seed, objects, s, e)``, and the agent and the action noise draw from
the same seed, so results do not depend on the number of worker processes or their order.

The episodes run as units of work (:class:`EvalUnit`: a count, a seed and a range of
``unit_episodes`` episodes) on an executor (:mod:`ha_lab.executors`: a pool of ``workers``
spawned processes by default, ``workers=1`` in-process; a Ray cluster; a Slurm array); each
worker builds the method once and keeps one env per object count, and runs each unit with the
executor's torch threads (one by default, on every executor: dSLATE's floats depend on the
thread count, see ``ha_lab.executors.units.set_threads``). A row's ``wall_s`` is its
units' seconds divided by the workers. With a store directory a killed run resumes: finished
units are kept there until the caller has written the rows. Options follow the paper's
analyses: Gaussian action noise (Fig. 8 left) and the horizon as a multiple of the fewest steps
(Fig. 8 right).
"""
from __future__ import annotations

import json
import math
import time
from collections import Counter
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np

from ha_msgs_py.files import json_text

from ..executors.local import process_executor
from ..executors.store import UnitStore
from ..executors.units import Executor, run_units, set_threads
from .config import EvalConfig
from .methods import MethodSpec, build_method

__all__ = ["episode_seed", "run_episode", "evaluate", "summarize", "EvalUnit", "eval_units",
           "run_unit"]


def episode_seed(seed: int, objects: int, seed_index: int, episode: int) -> int:
    """The reset seed of one evaluation episode (independent streams via SeedSequence)."""
    ss = np.random.SeedSequence([int(seed), int(objects), int(seed_index), int(episode)])
    return int(ss.generate_state(1, np.uint32)[0])


def run_episode(env, agent, seed: int, action_noise: float = 0.0) -> dict:
    """Reset with ``seed``, step the agent until the episode ends: fractional success, counts and
    the CPU seconds the episode took in this process (``cpu_s``: other jobs on the machine do not
    inflate it).

    The loop is :func:`ha_sim_bridge.episode.run_episode`; this counts the agent's action sources
    (``agent.last.source`` where the agent keeps its last decision) and, per source, what the env
    said each action did (``statuses``: ``{source: {action_status: count}}``; source ``"policy"``
    for an agent that keeps none).
    """
    from ha_sim_bridge.episode import run_episode as run

    order: list[str | None] = []  # each action's source, None where the agent keeps no ``last``

    def act(obs: dict, info: dict) -> np.ndarray:
        action = np.asarray(agent.act(obs, info), dtype=np.float32)
        last = getattr(agent, "last", None)
        order.append(None if last is None else last.source)
        return action

    start = time.process_time()
    result = run(env, act, seed, action_noise=action_noise, on_reset=agent.reset)
    statuses: dict[str, Counter] = {}
    for source, status in zip(order, result.statuses, strict=True):
        statuses.setdefault("policy" if source is None else source, Counter())[status] += 1
    return {"fractional_success": float(result.fractional_success), "steps": int(result.steps),
            "solved": result.solved, "newly_satisfied": float(result.newly_satisfied),
            "sources": dict(Counter(s for s in order if s is not None)),
            "statuses": {k: dict(v) for k, v in statuses.items()},
            "cpu_s": time.process_time() - start}


# ---- units of work -------------------------------------------------------------------------
@dataclass(frozen=True)
class EvalUnit:
    """Episodes [first, stop) of seed ``seed_index`` at ``objects`` objects."""

    objects: int
    seed_index: int
    first: int
    stop: int

    @property
    def name(self) -> str:
        return f"n{self.objects}-s{self.seed_index:03d}-e{self.first:05d}-{self.stop - 1:05d}"


def eval_units(config: EvalConfig) -> list[EvalUnit]:
    """Every unit of the protocol, ``unit_episodes`` episodes each (the most objects first: the
    longest units start first)."""
    step = config.unit_episodes
    return [EvalUnit(n, s, lo, min(lo + step, config.episodes))
            for n in sorted(config.objects, reverse=True) for s in range(config.seeds)
            for lo in range(0, config.episodes, step)]


#: this worker process's method and envs, for the job it ran last
_WORKER: dict = {}


def run_unit(job: tuple[MethodSpec, EvalConfig], unit: EvalUnit) -> dict:
    """Run one unit's episodes in this worker (the method built once per process and job, one
    env per object count): ``{"episodes": [run_episode's dicts], "wall_s": seconds}``."""
    spec, cfg = job
    key = json.dumps([spec.to_dict(), asdict(cfg)], sort_keys=True, default=str)
    if _WORKER.get("key") != key:
        for env in _WORKER.get("envs", {}).values():
            env.close()
        _WORKER.clear()
        _WORKER.update(key=key, method=build_method(spec), envs={})
    if spec.options.get("threads"):  # a method's own torch threads (MPC, BC, IQL) win
        set_threads(int(spec.options["threads"]))
    start = time.perf_counter()
    episodes = []
    for e in range(unit.first, unit.stop):
        seed = episode_seed(cfg.seed, unit.objects, unit.seed_index, e)
        env = _env(spec, cfg, unit.objects)
        agent = _WORKER["method"].make_agent(env, seed)
        episodes.append(run_episode(env, agent, seed, cfg.action_noise))
    return {"episodes": episodes, "wall_s": time.perf_counter() - start}


def _env(spec: MethodSpec, cfg: EvalConfig, objects: int):
    from ha_sim_bridge.envs import make_env

    envs = _WORKER["envs"]
    if objects not in envs:
        kw = {} if cfg.image_size is None else {"image_size": cfg.image_size}
        envs[objects] = make_env(spec.env, num_objects=objects, setting=cfg.setting,
                                 horizon_factor=cfg.horizon_factor, **kw)
    return envs[objects]


# ---- the protocol ---------------------------------------------------------------------------
def summarize(per_seed: np.ndarray) -> tuple[float, float]:
    """Mean and standard error over seeds: per_seed [S] -> (mean, se); se = 0 for one seed."""
    per_seed = np.asarray(per_seed, dtype=np.float64)
    se = float(per_seed.std(ddof=1) / math.sqrt(len(per_seed))) if len(per_seed) > 1 else 0.0
    return float(per_seed.mean()), se


def _row(spec: MethodSpec, cfg: EvalConfig, objects: int, results: list[dict], wall: float,
         extra: dict | None) -> dict:
    fs = np.array([[r["fractional_success"] for r in seed] for seed in results])  # [S, E]
    mean, se = summarize(fs.mean(axis=1))
    newly, newly_se = summarize(np.array([[r["newly_satisfied"] for r in seed]
                                          for seed in results]).mean(axis=1))
    flat = [r for seed in results for r in seed]
    sources = sum((Counter(r["sources"]) for r in flat), Counter())
    steps = sum(r["steps"] for r in flat)
    row = {"env": spec.env, "method": spec.name, "entities": spec.entities, "setting": cfg.setting,
           "objects": objects, "mean": round(mean, 4), "se": round(se, 4),
           "episodes": cfg.episodes,
           "seeds": cfg.seeds, "horizon": cfg.horizon_factor, "wall_s": round(wall, 2),
           "workers": cfg.workers,
           "action_noise": cfg.action_noise,
           "solved": round(float(np.mean([r["solved"] for r in flat])), 4),
           "steps_mean": round(steps / len(flat), 3), "newly_satisfied": round(newly, 4),
           "newly_satisfied_se": round(newly_se, 4),
           "episode_cpu_s": round(float(np.mean([r["cpu_s"] for r in flat])), 4)}
    if sources:
        row["action_sources"] = {k: round(v / max(steps, 1), 4)
                                 for k, v in sorted(sources.items())}
    statuses: dict[str, Counter] = {}
    for r in flat:
        for source, per in r["statuses"].items():
            statuses.setdefault(source, Counter()).update(per)
    # per source, the share of its actions that ended with each action_status (each row sums to 1)
    row["action_statuses"] = {source: {k: round(n / sum(per.values()), 4)
                                       for k, n in sorted(per.items())}
                              for source, per in sorted(statuses.items())}
    return row | dict(extra or {})


def evaluate(spec: MethodSpec, config: EvalConfig, extra: dict | None = None, *,
             executor: Executor | None = None, store: str | Path | None = None) -> list[dict]:
    """Run the protocol; one row per object count (see the module doc). ``extra`` joins each
    row.

    The units run on ``executor`` (default: the process pool of ``config.workers``); with
    ``store`` (a directory) each finished unit is kept there (:class:`UnitStore`) and a rerun
    runs only the others; the caller removes it once the rows are written.
    """
    build_method(spec)  # fail here, clearly, rather than in every worker
    own = executor is None
    executor = executor or process_executor(config.workers)
    units = eval_units(config)
    kept = (UnitStore(store, {"spec": spec.to_dict(), "config": _job_config(config),
                              "threads": executor.threads},
                      files=[spec.graph, spec.checkpoint, spec.options.get("mgs_graph")])
            if store is not None else None)
    done = {u: kept.load(u.name) for u in units} if kept is not None else {}
    done = {u: v for u, v in done.items() if v is not None}
    todo = [u for u in units if u not in done]
    try:
        for i, value in run_units(executor, partial(run_unit, (spec, config)), todo,
                                  [f"{spec.name} {spec.env} {u.name}" for u in todo],
                                  desc=f"{spec.name} {spec.env}", progress=config.progress,
                                  done=len(done)):
            value = json.loads(json_text(value, todo[i].name))  # as a resumed run reads it
            if kept is not None:
                kept.save(todo[i].name, value)
            done[todo[i]] = value
    finally:
        if own:
            executor.close()
    rows = []
    for n in config.objects:
        results = [[None] * config.episodes for _ in range(config.seeds)]
        wall = 0.0
        for u in (u for u in units if u.objects == n):
            results[u.seed_index][u.first:u.stop] = done[u]["episodes"]
            wall += done[u]["wall_s"]
        rows.append(_row(spec, config, n, results, wall / executor.workers,
                         {"executor": executor.name} | dict(extra or {})))
    return rows


def _job_config(config: EvalConfig) -> dict:
    """What the units compute depends on: the config but how many run at once, their size and
    the bar."""
    return {k: v for k, v in asdict(config).items()
            if k not in ("workers", "unit_episodes", "progress")}


def config_dict(config: EvalConfig) -> dict:
    return asdict(config)
