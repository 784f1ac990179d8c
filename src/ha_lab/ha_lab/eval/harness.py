"""The evaluation harness: the paper's protocol for any registered method (§3, Fig. 4, Tables 1-4).

For each object count, ``seeds`` x ``episodes`` episodes run; the score of a seed is the mean
fractional success of its episodes, and a row reports the mean over seeds and its standard
error (std with ddof=1 / sqrt(seeds)). Episode (objects, seed s, episode e) is reset with a seed
derived from ``(config.seed, objects, s, e)``, and the agent and the action noise draw from
the same seed, so results do not depend on the number of worker processes or their order.

Episodes run in ``workers`` spawned processes (each builds the method once and keeps one env
per object count); ``workers=1`` runs in-process. Options follow the paper's analyses: Gaussian
action noise (Fig. 8 left) and the horizon as a multiple of the fewest steps (Fig. 8 right).
"""
from __future__ import annotations

import math
import os
import sys
import time
from collections import Counter
from dataclasses import asdict

import numpy as np

from .config import EvalConfig
from .methods import MethodSpec, build_method

__all__ = ["episode_seed", "run_episode", "evaluate", "summarize", "limit_threads"]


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


# ---- worker processes ----------------------------------------------------------------------
_WORKER: dict = {}


def limit_threads(workers: int) -> int:
    """Give each of ``workers`` processes an equal share of the cores for torch (and OpenMP).

    Oversubscribed torch threads spin against each other and make an encode many times slower
    (benchmarks/results/design-choices.md). A positive ``OMP_NUM_THREADS`` already in the
    environment caps the share.
    """
    n = max(1, (os.cpu_count() or 1) // max(1, workers))
    user = os.environ.get("OMP_NUM_THREADS", "")
    if user.isdigit() and int(user) > 0:  # a cap the user set (other jobs share the machine)
        n = min(n, int(user))
    os.environ["OMP_NUM_THREADS"] = str(n)  # read by torch when it is first imported here
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)
    return n


def _init_worker(spec: MethodSpec, config: EvalConfig) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    limit_threads(config.workers)
    _WORKER.clear()
    _WORKER.update(spec=spec, config=config, method=build_method(spec), envs={})


def _env(objects: int):
    from ha_sim_bridge.envs import make_env

    envs, spec, cfg = _WORKER["envs"], _WORKER["spec"], _WORKER["config"]
    if objects not in envs:
        kw = {} if cfg.image_size is None else {"image_size": cfg.image_size}
        envs[objects] = make_env(spec.env, num_objects=objects, setting=cfg.setting,
                                 horizon_factor=cfg.horizon_factor, **kw)
    return envs[objects]


def _run_task(task: tuple[int, int, int]) -> tuple[int, int, int, dict]:
    objects, s, e = task
    cfg = _WORKER["config"]
    seed = episode_seed(cfg.seed, objects, s, e)
    env = _env(objects)
    agent = _WORKER["method"].make_agent(env, seed)
    return objects, s, e, run_episode(env, agent, seed, cfg.action_noise)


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


def evaluate(spec: MethodSpec, config: EvalConfig, extra: dict | None = None) -> list[dict]:
    """Run the protocol; one row per object count (see the module doc). ``extra`` joins each
    row."""
    from tqdm import tqdm

    rows = []
    pool = None
    build_method(spec)  # fail here, clearly, rather than in workers that the pool would respawn
    if config.workers > 1:
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(config.workers, _init_worker, (spec, config))
    else:
        _init_worker(spec, config)
    try:
        for n in config.objects:
            tasks = [(n, s, e) for s in range(config.seeds) for e in range(config.episodes)]
            results = [[None] * config.episodes for _ in range(config.seeds)]
            t0 = time.perf_counter()
            it = pool.imap_unordered(_run_task, tasks,
                                     chunksize=4) if pool else map(_run_task, tasks)
            for _, s, e, out in tqdm(it, total=len(tasks), desc=f"{spec.name} {spec.env} n={n}",
                                     unit="ep", disable=not config.progress):
                results[s][e] = out
            rows.append(_row(spec, config, n, results, time.perf_counter() - t0, extra))
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return rows


def config_dict(config: EvalConfig) -> dict:
    return asdict(config)
