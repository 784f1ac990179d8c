"""The evaluation harness: protocol arithmetic, reproducibility, the registry and the outputs."""
import json
import time
from types import SimpleNamespace

import numpy as np
import pytest

from ha_lab.eval.config import EvalConfig
from ha_lab.eval.harness import episode_seed, evaluate, summarize
from ha_lab.eval.methods import MethodSpec, available_methods, get_method, register_method
from ha_lab.eval.report import format_table, read_results
from ha_lab.eval.rows import ROW_KEYS
from ha_msgs_py.entities import Entities


def _register(monkeypatch, name: str, agent) -> None:
    """A test method ``name`` whose agent for each episode is ``agent(env)``; it leaves with the
    test."""
    from ha_lab.eval import methods

    monkeypatch.setattr(methods, "METHODS", dict(methods.METHODS))
    register_method(name)(lambda spec: SimpleNamespace(make_agent=lambda env, seed: agent(env)))


def test_summarize_is_mean_and_standard_error_over_seeds():
    mean, se = summarize([0.5, 1.0, 0.75, 0.75])
    assert mean == pytest.approx(0.75)
    assert se == pytest.approx(np.std([0.5, 1.0, 0.75, 0.75], ddof=1) / 2)
    assert summarize([0.3]) == (pytest.approx(0.3), 0.0)


def test_episode_seeds_are_distinct_and_stable():
    seeds = {episode_seed(0, n, s, e) for n in (4, 5) for s in range(3) for e in range(20)}
    assert len(seeds) == 120
    assert episode_seed(0, 4, 1, 2) == episode_seed(0, 4, 1, 2) != episode_seed(1, 4, 1, 2)


def test_registry_knows_the_methods_and_rejects_unknown_ones(monkeypatch):
    class Still:
        def __init__(self, env):
            pass

        def reset(self, obs, info):
            pass

        def act(self, obs, info):
            deadline = time.process_time() + 0.01  # 10 ms of CPU per step, 8 steps
            while time.process_time() < deadline:
                pass
            return np.zeros(6, np.float32)

    _register(monkeypatch, "_test_still", Still)
    assert {"ha", "rand", "bc", "iql", "mpc", "mgs"} <= set(available_methods())
    with pytest.raises(ValueError, match="unknown method"):
        get_method("nope")
    rows = evaluate(MethodSpec("_test_still", "block-rearrange"),
                    EvalConfig(objects=(4,), episodes=2, seeds=2, workers=1, progress=False))
    assert rows[0]["mean"] == 0.0 and rows[0]["steps_mean"] == 8.0  # 2 x 4 min steps, all wasted
    # the agent's 80 ms of CPU per episode, plus the env's
    assert 0.08 <= rows[0]["episode_cpu_s"] < 2.0
    assert rows[0]["workers"] == 1
    assert list(rows[0]["action_statuses"]) == ["policy"]  # an agent without ``last``
    assert sum(rows[0]["action_statuses"]["policy"].values()) == pytest.approx(1.0)
    monkeypatch.undo()
    assert "_test_still" not in available_methods()


def test_a_tiny_eval_run_writes_results_table_and_figure(tmp_path):
    from ha_lab.cli import main

    out = tmp_path / "eval"
    argv = ["eval", "--env", "block-rearrange", "--method", "ha", "--objects", "4", "5",
            "--episodes", "3", "--seeds", "2", "--workers", "1", "--out", str(out)]
    assert main(argv) == 0
    assert main(["eval", "--env", "block-rearrange", "--method", "rand", "--objects", "4", "5",
                 "--episodes",
                 "3", "--seeds", "2", "--workers", "1", "--out", str(out), "--append"]) == 0
    rows = read_results(out / "results.json")
    assert len(rows) == 4 and all(set(ROW_KEYS) <= set(r) for r in rows)
    ha = [r for r in rows if r["method"] == "ha"]
    assert all(r["mean"] == 1.0 and r["se"] == 0.0 and r["episodes"] == 3 and r["seeds"] == 2
               for r in ha)
    table = (out / "table.md").read_text()
    assert "| Method | 4 | 5 |" in table and "| ha (oracle) | 1.00 ± 0.00 | 1.00 ± 0.00 |" in table
    png = (out / "success_vs_objects.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_results_do_not_depend_on_workers():
    spec = MethodSpec("ha", "block-rearrange", options={"control": {"sample": "categorical"}})
    cfg = dict(objects=(6,), episodes=3, seeds=2, progress=False, action_noise=0.02)
    one = evaluate(spec, EvalConfig(workers=1, **cfg))
    two = evaluate(spec, EvalConfig(workers=2, **cfg))
    keep = ("mean", "se", "steps_mean", "solved")
    assert [{k: r[k] for k in keep} for r in one] == [{k: r[k] for k in keep} for r in two]


def test_bad_input_fails_with_one_clear_line(tmp_path, capsys):
    from ha_lab.cli import main

    assert main(["eval", "--env", "block-rearrange", "--method", "ha", "--graph",
                 str(tmp_path / "none"),
                 "--episodes", "1", "--seeds", "1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no graph at" in err[0]
    with pytest.raises(ValueError):
        EvalConfig(episodes=0)


def test_table_layout_for_sweeps():
    rows = [{"env": "e", "method": "ha", "entities": "oracle", "setting": "complete", "objects": n,
             "mean": 0.5, "se": 0.01, "episodes": 1, "seeds": 1, "horizon": 2.0, "wall_s": 0.0,
             "sweep": "clusters", "value": v} for n in (4, 5) for v in (16, 32)]
    table = format_table(rows)
    assert "| clusters | 4 | 5 |" in table and "| 16 | 0.50 ± 0.01 | 0.50 ± 0.01 |" in table
    assert json.loads(json.dumps(rows)) == rows


class _RecordingPerception:
    """Stands in for ha_perception.api.Perception: records the K of every encode call."""

    def __init__(self):
        self.calls = []

    def encode(self, images, num_slots=None, iterations=None, seed=0):
        self.calls.append((len(images), num_slots))
        k = num_slots
        return Entities(np.zeros((len(images), k, 2)), np.zeros((len(images), k, 2)),
                        np.zeros((len(images), k, 4)))


@pytest.mark.parametrize("fixed, objects, expected", [(None, 4, 5), (None, 7, 8), (6, 7, 6)])
def test_dslate_source_uses_objects_plus_one_slots_unless_fixed(fixed, objects, expected):
    from ha_lab.eval.entity_sources import DslateSource

    perception = _RecordingPerception()
    source = DslateSource(perception, num_slots=fixed)
    obs = {"image": np.zeros((8, 8, 3), np.uint8), "goal": np.zeros((8, 8, 3), np.uint8)}
    info = {"colors": np.zeros((objects, 3))}
    current, goal = source(obs, info)
    current2, goal2 = source(obs, info)
    assert current.num_slots == goal.num_slots == current2.num_slots == expected
    # the goal is encoded once per episode
    assert perception.calls == [(2, expected), (1, expected)]
    source.reset()
    source(obs, {"colors": np.zeros((objects + 1, 3))})
    assert perception.calls[-1] == (2, fixed or objects + 2)


def test_the_table_adds_newly_satisfied_where_it_differs_from_fractional_success():
    from ha_lab.eval.report import format_table

    base = {"env": "block-stack", "method": "rand", "entities": "oracle", "setting": "complete",
            "episodes": 10, "seeds": 2, "horizon": 2.0, "wall_s": 1.0}
    rows = [base | {"objects": 4, "mean": -0.01, "se": 0.004, "newly_satisfied": 0.03,
                    "newly_satisfied_se": 0.01},
            base | {"objects": 7, "mean": 0.02, "se": 0.005, "newly_satisfied": 0.05,
                    "newly_satisfied_se": 0.02}]
    table = format_table(rows)
    assert "| rand (oracle) | -0.01 ± 0.00 | 0.02 ± 0.01 |" in table
    assert ("| rand (oracle) | 0.03 ± 0.01 | 0.05 ± 0.02 |" in table
            and "unsatisfied at reset" in table)
    # the rearrange envs: nothing holds at reset
    same = [r | {"newly_satisfied": r["mean"]} for r in rows]
    assert "unsatisfied at reset" not in format_table(same)
    # differs below the tables' two decimals
    near = [r | {"newly_satisfied": r["mean"] + 0.002} for r in rows]
    assert "unsatisfied at reset" not in format_table(near)


def test_each_action_status_is_counted_under_the_source_that_chose_the_action(monkeypatch):
    """Edge actions (the oracle's moves) and random ones (a pick far from every cube) alternate."""
    class Alternate:
        def __init__(self, env):
            self.env = env

        def reset(self, obs, info):
            self.step = 0

        def act(self, obs, info):
            edge = self.step % 2 == 0
            self.step += 1
            self.last = SimpleNamespace(source="edge" if edge else "random")
            return (self.env.oracle_action() if edge
                    else np.array([0.9, 0.9, 0, 0, 0, 0], np.float32))

    _register(monkeypatch, "_test_alternate", Alternate)
    rows = evaluate(MethodSpec("_test_alternate", "block-rearrange"),
                    EvalConfig(objects=(4,), episodes=2, seeds=1, workers=1, progress=False))
    row = rows[0]
    assert row["action_statuses"] == {"edge": {"moved": 1.0}, "random": {"missed": 1.0}}
    assert row["action_sources"]["edge"] == pytest.approx(row["action_sources"]["random"], abs=0.2)
    assert row["mean"] == 1.0  # four oracle moves solve 4 objects within the 8-step horizon


def test_a_clusters_sweep_reads_the_entities_once_and_builds_one_graph_per_value(
    tmp_path, monkeypatch, capsys):
    from ha_lab.cli import main
    from ha_lab.eval import entity_sources
    from ha_planner.graph_files import load_graph
    from ha_sim_bridge.dataset import generate

    generate("block-rearrange", tmp_path / "data", episodes=30, num_objects=4, progress=False)
    calls = []
    original = entity_sources.dataset_chunks
    monkeypatch.setattr(entity_sources, "dataset_chunks",
                        lambda *a, **kw: calls.append(kw.get("max_episodes"))
                        or original(*a, **kw))
    out = tmp_path / "o"
    assert main(["eval", "--env", "block-rearrange", "--method", "ha", "--entities", "oracle",
                 "--objects", "4",
                 "--episodes", "2", "--seeds", "1", "--workers", "1", "--sweep", "clusters",
                 "--values", "4", "16", "--data", str(tmp_path / "data"), "--out", str(out)]) == 0
    assert calls == [None]
    assert [load_graph(out / "graphs" / f"clusters-{v}").meta.num_clusters
            for v in (4, 16)] == [4, 16]
    rows = read_results(out / "results.json")
    assert sorted((r["sweep"], r["value"]) for r in rows) == [("clusters", 4), ("clusters", 16)]
    capsys.readouterr()
    assert main(["eval", "--env", "block-rearrange", "--method", "ha", "--entities", "oracle",
                 "--objects", "4",
                 "--episodes", "1", "--seeds", "1", "--workers", "1", "--sweep", "buffer",
                 "--values", "10", "20",
                 "--data", str(tmp_path / "data"), "--out", str(tmp_path / "b")]) == 0
    assert calls == [None, 10, 20]  # a buffer sweep reads a different share of the data each time


def test_new_rows_record_their_commit_and_command_and_old_rows_keep_theirs(tmp_path, monkeypatch):
    import json
    import sys

    from ha_lab.eval.report import write_results
    from ha_msgs_py.provenance import git_state

    base = {"env": "block-rearrange", "method": "rand", "entities": "oracle",
            "setting": "complete",
            "mean": 0.1, "se": 0.0, "episodes": 2, "seeds": 1, "horizon": 2.0, "wall_s": 1.0}
    old = base | {"objects": 4, "git_commit": "0" * 40, "command": "ha eval --objects 4"}
    (tmp_path / "results.json").write_text(json.dumps([old]))
    monkeypatch.setattr(sys, "argv", ["/somewhere/bin/ha", "eval", "--objects", "5"])
    write_results([base | {"objects": 5}], tmp_path, append=True)
    rows = {r["objects"]: r for r in json.loads((tmp_path / "results.json").read_text())}
    assert rows[4]["git_commit"] == "0" * 40 and rows[4]["command"] == "ha eval --objects 4"
    assert rows[5]["git_commit"] == git_state()[0] and rows[5]["command"] == "ha eval --objects 5"
    assert rows[5]["git_dirty"] in (True, False)


def test_the_harness_refuses_a_graph_built_on_other_dslate_weights(tmp_path):
    """The planner node's gate in `ha eval`: HA (and MGS, which binds to HA's graph) check the
    first slot states of the entity source against the graph, so the shipped dSLATE graph does not
    run on other weights."""
    from ha_lab.eval.methods import build_method
    from ha_msgs_py.errors import UsageError
    from ha_perception.checkpoint import weights_fingerprint
    from ha_planner.graph_files import load_graph
    from ha_planner.shipped import default_graph_dir
    from ha_sim_bridge.envs import make_env

    from node_doubles import untrained_checkpoint

    checkpoint = untrained_checkpoint(tmp_path)
    graph_dir = default_graph_dir("block-rearrange", "dslate")
    sha = load_graph(graph_dir).meta.checkpoint_sha
    assert sha and sha != weights_fingerprint(checkpoint)
    method = build_method(MethodSpec("ha", "block-rearrange", entities="dslate",
                                     checkpoint=str(checkpoint), device="cpu"))
    env = make_env("block-rearrange", num_objects=4)
    try:
        obs, info = env.reset(seed=0)
        agent = method.make_agent(env, seed=0)
        agent.reset(obs, info)
        with pytest.raises(UsageError) as refused:
            agent.act(obs, info)
    finally:
        env.close()
    assert str(refused.value) == (
        f"{graph_dir} does not fit the dslate entities: slot states come from dSLATE weights "
        f"{weights_fingerprint(checkpoint)}, but the graph was built on {sha} ({checkpoint})")


def test_the_harness_runs_the_gate_on_the_oracle_source_too():
    """A shipped oracle graph fits the oracle source; one that records other widths is refused."""
    import dataclasses

    from ha_lab.eval.entity_sources import CheckedSource, OracleSource
    from ha_msgs_py.errors import UsageError
    from ha_planner.graph_files import load_graph
    from ha_planner.shipped import default_graph_dir
    from ha_sim_bridge.envs import make_env

    graph = load_graph(default_graph_dir("block-rearrange", "oracle"))
    env = make_env("block-rearrange", num_objects=4)
    try:
        obs, info = env.reset(seed=0)
    finally:
        env.close()
    current, goal = CheckedSource(OracleSource(), graph, "oracle", "g")(obs, info)
    assert current.num_slots == goal.num_slots == 5
    widths = {"z": 1, "s": 2, "attn": 256}
    other = dataclasses.replace(graph, meta=dataclasses.replace(graph.meta, entity_widths=widths))
    with pytest.raises(UsageError,
                       match="^g does not fit the oracle entities: slot states have widths "):
        CheckedSource(OracleSource(), other, "oracle", "g")(obs, info)


def _shipped_dslate(env: str) -> bool:
    from ha_perception.api import default_checkpoint
    from ha_planner.shipped import default_graph_dir

    return default_graph_dir(env, "dslate").is_dir() and default_checkpoint(env).is_dir()


@pytest.mark.skipif(not _shipped_dslate("block-rearrange"), reason="no shipped dSLATE graph")
def test_ha_eval_refuses_a_dslate_graph_on_its_default_oracle_entities_in_one_line(tmp_path,
                                                                                    capsys):
    """Issue #28: a matmul traceback before; the gate's graph part runs before anything loads."""
    from ha_lab.cli import main
    from ha_planner.shipped import default_graph_dir

    graph = default_graph_dir("block-rearrange", "dslate")
    rc = main(["eval", "--env", "block-rearrange", "--graph", str(graph), "--out",
               str(tmp_path / "ev"), "--episodes", "1", "--seeds", "1", "--workers", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err[-1] == (
        f"ha eval: error: {graph} does not fit the oracle entities: the graph was built on dslate "
        "entities, but entities is 'oracle'")
    assert not (tmp_path / "ev" / "results.json").exists()


@pytest.mark.skipif(not (_shipped_dslate("block-rearrange") and _shipped_dslate("block-stack")),
                    reason="no shipped dSLATE checkpoints")
def test_ha_eval_refuses_a_graph_built_on_another_envs_checkpoint_in_one_line(tmp_path, capsys):
    """Issue #28's reproduction: a block-stack graph built with the block-rearrange checkpoint,
    evaluated on block-stack's own (shipped) weights, scored 0.000 with rc 0. ``ha graph build``
    now refuses that checkpoint by the env its config.json names (issue 40); one whose config was
    edited to say block-stack still builds, and ``ha eval`` refuses the pair by its weights."""
    import json
    import shutil

    from ha_lab.cli import main
    from ha_perception.api import default_checkpoint
    from ha_perception.checkpoint import weights_fingerprint

    real = default_checkpoint("block-rearrange")
    assert main(["data", "generate", "--env", "block-stack", "--episodes", "4", "--shard-size",
                 "2", "--out", str(tmp_path / "ds")]) == 0
    build = ["graph", "build", "--env", "block-stack", "--data", str(tmp_path / "ds"),
             "--entities", "dslate", "--clusters", "8", "--out", str(tmp_path / "g")]
    capsys.readouterr()
    assert main([*build, "--checkpoint", str(real)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"ha graph: error: checkpoint {real} was trained on block-rearrange, not block-stack; "
        f"give --checkpoint a block-stack checkpoint (or none: the shipped one)"]
    assert not (tmp_path / "g").exists()
    other = shutil.copytree(real, tmp_path / "disguised")
    meta = json.loads((other / "config.json").read_text())
    (other / "config.json").write_text(json.dumps(meta | {"env": "block-stack"}))
    assert main([*build, "--checkpoint", str(other)]) == 0
    capsys.readouterr()
    rc = main(["eval", "--env", "block-stack", "--entities", "dslate", "--graph",
               str(tmp_path / "g"), "--out", str(tmp_path / "ev"), "--episodes", "1", "--seeds",
               "1", "--workers", "1", "--device", "cpu"])
    err = capsys.readouterr().err.strip().splitlines()
    own = weights_fingerprint(default_checkpoint("block-stack"))
    assert rc == 2 and err[-1] == (
        f"ha eval: error: {tmp_path / 'g'} does not fit the dslate entities: slot states come "
        f"from dSLATE weights {own}, but the graph was built on {weights_fingerprint(other)}")
    assert not (tmp_path / "ev" / "results.json").exists()
