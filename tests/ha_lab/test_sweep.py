"""``ha sweep`` (ha_lab.eval.grid, ha_lab.cli.sweep): a declared grid over one eval or graph
option, one results file and the Fig. 7 plot; a killed sweep resumes with the graphs it built."""
import json

import pytest
from executor_units import killed_after

from ha_lab.cli import main
from ha_lab.eval.grid import axis_kind, parse_values
from ha_lab.eval.report import read_results
from ha_lab.eval.rows import measurement
from ha_msgs_py.errors import UsageError


def test_values_are_a_range_or_a_list_of_the_options_type():
    assert parse_values("clusters", "16:50:2", int) == tuple(range(16, 51, 2))
    assert parse_values("support", "0.5,0.7,0.9,1.0", float) == (0.5, 0.7, 0.9, 1.0)
    assert parse_values("support", "0.1:0.3:0.1", float) == (0.1, 0.2, 0.3)
    assert [type(v) for v in parse_values("action_noise", "0,1", float)] == [float, float]
    assert parse_values("sample", "categorical,argmax", str) == ("categorical", "argmax")
    with pytest.raises(UsageError, match="need A <= B and STEP > 0"):
        parse_values("clusters", "50:16:2", int)
    with pytest.raises(UsageError, match="must be int"):
        parse_values("clusters", "16,1.5", int)


def test_each_option_is_what_it_changes():
    assert axis_kind("clusters", "ha")[:2] == ("graph", "num_clusters")
    assert axis_kind("precondition_support", "ha")[:2] == ("graph", "precondition_support")
    assert axis_kind("support", "ha")[:2] == ("graph", "precondition_support")
    assert axis_kind("buffer", "ha")[:2] == ("buffer", "buffer")
    assert axis_kind("slots", "ha")[:2] == ("spec", "num_slots")
    assert axis_kind("action_noise", "rand")[:2] == ("eval", "action_noise")
    assert axis_kind("free_destination", "ha")[:2] == ("option", "free_destination")
    with pytest.raises(UsageError, match="cannot sweep 'nope' for ha; options: buffer, slots"):
        axis_kind("nope", "ha")


@pytest.fixture(scope="module")
def block_stack_data(tmp_path_factory):
    from ha_sim_bridge.dataset import generate

    root = tmp_path_factory.mktemp("data") / "block-stack"
    generate("block-stack", root, episodes=30, num_objects=4, progress=False)
    return root


SWEEP = ["sweep", "--env", "block-stack", "--method", "ha", "--entities", "oracle",
         "--objects", "4", "--episodes", "2", "--seeds", "2", "--unit-episodes", "1",
         "--workers", "1", "--no-progress"]


def test_a_graph_option_sweep_writes_one_results_file_and_the_plot(block_stack_data, tmp_path):
    from ha_planner.graph_files import load_graph

    out = tmp_path / "o"
    assert main(SWEEP + ["--data", str(block_stack_data), "--clusters", "12",
                         "--option", "precondition_support=0.5,1.0", "--out", str(out)]) == 0
    rows = read_results(out / "results.json")
    assert [(r["sweep"], r["value"], r["variant"]) for r in rows] == [
        ("support", 0.5, "num_clusters=12"), ("support", 1.0, "num_clusters=12")]
    for v in (0.5, 1.0):
        meta = load_graph(out / "graphs" / f"support-{v}").meta
        assert (meta.build.precondition_support, meta.num_clusters) == (v, 12)
    assert (out / "sweep_support.png").read_bytes()[:4] == b"\x89PNG"
    assert "sweep over support" in (out / "table.md").read_text()
    assert not (out / ".units").exists()


def test_an_eval_option_sweep_needs_no_data_and_matches_ha_eval(tmp_path):
    out = tmp_path / "o"
    argv = SWEEP + ["--option", "action_noise=0,0.05", "--option", "sample=argmax"]
    assert main(argv + ["--out", str(out)]) == 0
    rows = read_results(out / "results.json")
    assert [(r["sweep"], r["value"], r["action_noise"]) for r in rows] == [
        ("action_noise", 0.0, 0.0), ("action_noise", 0.05, 0.05)]
    assert main(["eval", *SWEEP[1:], "--action-noise", "0.05", "--option", "sample=argmax",
                 "--out", str(tmp_path / "e")]) == 0
    (alone,) = read_results(tmp_path / "e" / "results.json")
    same = {k: v for k, v in measurement(rows[1]).items() if k not in ("sweep", "value")}
    assert same == measurement(alone)


def test_a_sweep_sweeps_exactly_one_option_in_one_line(block_stack_data, tmp_path, capsys):
    rc = main(SWEEP + ["--data", str(block_stack_data), "--clusters", "8,12", "--support",
                       "0.5,1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == ["ha sweep: error: ha sweep sweeps one option, and clusters and "
                               "support have several values"]
    assert main(SWEEP + ["--option", "action_noise=0.1", "--option", "sample=argmax",
                         "--out", str(tmp_path / "q")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "ha sweep: error: ha sweep needs one option of two or more values: --option "
        "KEY=VALUES, --clusters or --support"]
    assert main(SWEEP + ["--clusters", "8,12", "--out", str(tmp_path / "p")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "ha sweep: error: sweeping clusters rebuilds the graph: it needs --data"]


def test_a_killed_sweep_resumes_with_its_graphs_and_units(block_stack_data, tmp_path):
    argv = SWEEP + ["--data", str(block_stack_data), "--clusters", "8,12"]
    out = tmp_path / "killed"
    done = killed_after(5, argv + ["--out", str(out)])  # value 8's 4 units, one of value 12's
    assert done.returncode == 137, done.stderr[-2000:]
    built = {v: (out / "graphs" / f"clusters-{v}" / "graph.npz").stat().st_mtime_ns
             for v in (8, 12)}
    assert main(argv + ["--out", str(out)]) == 0
    assert {v: (out / "graphs" / f"clusters-{v}" / "graph.npz").stat().st_mtime_ns
            for v in (8, 12)} == built  # the same data and config: kept, not rebuilt
    assert main(argv + ["--out", str(tmp_path / "whole")]) == 0
    rows = [json.loads((d / "results.json").read_text()) for d in (out, tmp_path / "whole")]
    assert [measurement(r) for r in rows[0]] == [measurement(r) for r in rows[1]]
