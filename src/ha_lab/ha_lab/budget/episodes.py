"""The error budget's episodes: dSLATE control, scored step by step against an oracle shadow.

:class:`BudgetAgent` acts as the dSLATE agent of ``ha eval`` and, before each action, explains
the same simulator state through the oracle agent's policy (which never acts) and scores the step
with :func:`ha_lab.budget.attribution.attribute`; :func:`run_cell` runs the ``--seed`` tasks of one
env, preset and object count that way, and once more on oracle entities alone (both success
rates). ``benchmarks/bench_error_budget.py`` writes the tables.
"""
from __future__ import annotations

import time
from collections import Counter

import numpy as np

from ha_lab.eval.harness import episode_seed, run_episode
from ha_lab.eval.methods import MethodSpec, build_method
from ha_planner.graph import TransitionGraph

from .attribution import attribute, move_of, node_points, place_key, reference, slot_objects, view

__all__ = ["BudgetAgent", "run_cell", "transplant_preconditions"]


class BudgetAgent:
    """Acts as the dSLATE agent; scores each of its steps against the oracle shadow."""

    def __init__(self, dslate, oracle, env) -> None:
        self.d, self.o, self.env = dslate, oracle, env
        self.last = None
        self.steps: list[dict] = []

    def reset(self, obs: dict, info: dict) -> None:
        self.d.reset(obs, info)
        self.o.reset(obs, info)

    def act(self, obs: dict, info: dict) -> np.ndarray:
        from ha_sim_bridge.oracle import token_masks

        env, n = self.env, len(info["colors"])
        cur_d, goal_d = self.d.source(obs, info)
        explained = self.d.policy.explain(cur_d, goal_d)
        action, dec = self.d.policy.act(cur_d, goal_d)
        said = explained.decision
        if (said.source, said.k, said.i, said.j) != (dec.source, dec.k, dec.i, dec.j):
            raise RuntimeError(f"explain chose {said.source} k={said.k}, act {dec.source} "
                               f"k={dec.k}")
        self.last = dec
        t = cur_d.attn.shape[-1]
        token = info["segmentation"].shape[-1] // int(round(t ** 0.5))
        cur_obj = slot_objects(cur_d.attn, token_masks(info["segmentation"], n, token)[:n])
        goal_obj = slot_objects(goal_d.attn, token_masks(info["goal_segmentation"], n, token)[:n])

        def key(p):
            return place_key(env, p)

        dv = view(explained, self.d.policy.graph, cur_obj, goal_obj, n, key)
        cur_o, goal_o = self.o.source(obs, info)
        shadow = self.o.policy.explain(cur_o, goal_o)
        ids = np.where(np.arange(cur_o.num_slots) < n, np.arange(cur_o.num_slots), -1)
        ov = view(shadow, self.o.policy.graph, ids, ids, n, key)
        kind, actions = reference(shadow)
        pos = info["positions"]
        ref = [move_of(env, pos, a) for a in actions]
        outcome, detail = attribute(dv, ov, move_of(env, pos, action), kind, ref,
                                    float(env.goal_threshold))
        self.steps.append({"outcome": outcome, "detail": detail, "dslate": dec.source,
                           "oracle": kind})
        return np.asarray(action, np.float32)


def transplant_preconditions(dslate: TransitionGraph, oracle: TransitionGraph,
                             env) -> TransitionGraph:
    """A diagnostic, not a fix: the dSLATE graph with the oracle graph's preconditions carried
    over by place (node j needs node m where an oracle node of j's place needs one of m's). Of
    dSLATE nodes sharing a place, only the most visited stands as a precondition (every node of
    a precondition set must be held)."""
    from dataclasses import replace

    def keys(g):
        return [repr(place_key(env, p)) for p in node_points(g)]

    kd, ko = keys(dslate), keys(oracle)
    need = {(ko[j], ko[m]) for j, m in zip(*np.nonzero(oracle.precondition), strict=True)}
    main = {}
    for m in np.argsort(-dslate.node_count, kind="stable"):
        main.setdefault(kd[m], int(m))
    pre = np.zeros_like(dslate.precondition)
    for j in range(dslate.num_nodes):
        for key_m, m in main.items():
            pre[j, m] = (kd[j], key_m) in need and m != j
    return replace(dslate, precondition=pre)


def run_cell(env_name: str, preset: str, objects: int, episodes: int, seed: int,
             dslate_graph: str | None = None) -> dict:
    """Counts of the step outcomes, details, decision sources and both success rates
    (``dslate_graph``: a graph directory in place of the shipped dSLATE graph)."""
    from ha_sim_bridge.envs import make_env

    env = make_env(env_name, num_objects=objects)
    opts = {"preset": preset}
    dm = build_method(MethodSpec("ha", env_name, "dslate", graph=dslate_graph, options=opts,
                                 device="cpu"))
    om = build_method(MethodSpec("ha", env_name, "oracle", options=opts))
    outcomes, details, pairs = Counter(), Counter(), Counter()
    fs_d, fs_o, solved_d, solved_o, steps = [], [], [], [], 0
    t0 = time.process_time()
    try:
        for e in range(episodes):
            s = episode_seed(seed, objects, 0, e)
            agent = BudgetAgent(dm.make_agent(env, s), om.make_agent(env, s), env)
            res = run_episode(env, agent, s)
            ores = run_episode(env, om.make_agent(env, s), s)
            fs_d.append(res["fractional_success"])
            solved_d.append(res["solved"])
            fs_o.append(ores["fractional_success"])
            solved_o.append(ores["solved"])
            for st in agent.steps:
                outcomes[st["outcome"]] += 1
                if st["detail"]:
                    details[f"{st['outcome']}: {st['detail']}"] += 1
                pairs[f"{st['dslate']} / {st['oracle']}"] += 1
            steps += len(agent.steps)
    finally:
        env.close()
    return {"env": env_name, "preset": preset, "objects": objects, "episodes": episodes,
            "seed": seed, "steps": steps, "outcomes": dict(sorted(outcomes.items())),
            "details": dict(sorted(details.items())),
            "sources_dslate_oracle": dict(sorted(pairs.items())),
            "dslate_fractional_success": round(float(np.mean(fs_d)), 4),
            "oracle_fractional_success": round(float(np.mean(fs_o)), 4),
            "dslate_solved": round(float(np.mean(solved_d)), 4),
            "oracle_solved": round(float(np.mean(solved_o)), 4),
            "cpu_s": round(time.process_time() - t0, 1),
            "graphs": {k: {"nodes": int(m.graph.num_nodes),
                           "precondition_entries": int(m.graph.precondition.sum()),
                           "nodes_with_preconditions": int(m.graph.precondition.any(1).sum())}
                       for k, m in (("dslate", dm), ("oracle", om))}}
