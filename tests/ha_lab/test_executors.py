"""The executor seam on this machine (ha_lab.executors): in-process and the process pool run the
same units to the same values, retry a failed unit once and then name it, and a killed run
resumes from its finished units; a missing extra is one line. Ray and submitit:
test_executors_ray.py, test_executors_slurm.py."""
import sys

import pytest
from executor_units import (
    KILLED_EVAL,
    check_runs_units,
    dies_on_three,
    dies_on_three_beside_slow_ones,
    eval_rows,
    generate_with,
    resume_killed_eval,
    shard_bytes,
)

from ha_lab.executors import ExecutorConfig, UnitFailed, make_executor, run_units
from ha_lab.executors.local import InProcess, ProcessPool
from ha_msgs_py.errors import UsageError


@pytest.fixture(scope="module")
def pool():
    executor = ProcessPool(2)
    yield executor
    executor.close()


def test_in_process_and_pool_run_every_unit_retry_once_and_name_a_failing_one(pool, tmp_path):
    check_runs_units(InProcess(), tmp_path / "a")
    check_runs_units(pool, tmp_path / "b")


def test_every_unit_runs_with_the_executors_torch_threads(pool):
    import torch
    from executor_units import torch_threads

    before = torch.get_num_threads()
    try:
        for executor in (InProcess(2), InProcess(1), pool):
            got = run_units(executor, torch_threads, [0, 1, 2], ["a", "b", "c"], desc="t",
                            progress=False)
            assert {v for _, v in got} == {executor.threads}
    finally:
        torch.set_num_threads(before)


def test_an_intended_error_is_raised_as_it_is_without_a_retry(tmp_path):
    from executor_units import refuses_three

    with pytest.raises(UsageError, match="^bad input 3$"):
        list(run_units(InProcess(), refuses_three, [1, 2, 3], ["a", "b", "c"], desc="t",
                       progress=False))


def test_a_unit_that_kills_its_worker_is_retried_on_a_new_pool_then_named():
    executor = ProcessPool(2)
    try:
        with pytest.raises(UnitFailed, match=r"unit u3 failed twice .*process-pool worker"):
            list(run_units(executor, dies_on_three, list(range(5)), [f"u{i}" for i in range(5)],
                           desc="t", progress=False))
        # the pool is replaced: the next map runs
        assert sorted(v for _, v in run_units(executor, abs, [1, -2], ["a", "b"], desc="t",
                                              progress=False)) == [1, 2]
    finally:
        executor.close()


def test_only_the_unit_that_kills_its_worker_is_lost_not_those_beside_it():
    """Units 2 and 3 run side by side, and 3 kills its worker: only 3 is lost, and named; 2 and
    4 finish (on one shared pool, 2 died with it on both tries and was named instead)."""
    executor = ProcessPool(2)
    got: list = []
    try:
        with pytest.raises(UnitFailed, match=r"^unit u3 failed twice .*process-pool worker"):
            got.extend(run_units(executor, dies_on_three_beside_slow_ones, list(range(5)),
                                 [f"u{i}" for i in range(5)], desc="t", progress=False))
    finally:
        executor.close()
    assert sorted(v for _, v in got) == [0, 1, 2, 4]


def test_eval_rows_are_the_same_in_process_and_on_the_pool_at_any_unit_size(pool):
    one = eval_rows(InProcess())
    assert eval_rows(pool) == one
    assert eval_rows(pool, unit_episodes=3) == one


def test_a_killed_eval_resumes_from_its_finished_units_on_the_pool(tmp_path, monkeypatch):
    resume_killed_eval(tmp_path, ProcessPool(2), monkeypatch)


def test_a_failed_eval_unit_writes_nothing_and_names_the_unit(tmp_path, monkeypatch, capsys):
    from ha_lab.cli import main
    from ha_lab.eval import harness

    real = harness.run_unit

    def run_unit(job, unit):
        if unit.objects == 5 and unit.seed_index == 1 and unit.first == 2:
            raise RuntimeError("the simulator went away")
        return real(job, unit)

    monkeypatch.setattr(harness, "run_unit", run_unit)
    out = tmp_path / "o"
    assert main(KILLED_EVAL + ["--workers", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("ha eval: error: unit ha block-rearrange n5-s001-e00002-00003 "
                              "failed twice on the process executor; last on worker ")
    assert err[-1].endswith(": RuntimeError: the simulator went away")
    assert not (out / "results.json").exists()
    assert len(list((out / ".units").glob("*/n*.json"))) == 7  # the others, for a rerun


def test_data_shards_are_byte_identical_on_the_pool_and_a_rerun_makes_only_missing_ones(
        pool, tmp_path):
    from ha_sim_bridge.dataset import generate

    generate("block-rearrange", tmp_path / "a", episodes=6, shard_size=2, progress=False)
    generate_with(pool, tmp_path / "b")
    assert shard_bytes(tmp_path / "a") == shard_bytes(tmp_path / "b") and len(
        shard_bytes(tmp_path / "a")) == 3
    (tmp_path / "b" / "shard-00001.h5").unlink()
    kept = (tmp_path / "b" / "shard-00000.h5").stat().st_mtime_ns
    generate_with(pool, tmp_path / "b")
    assert shard_bytes(tmp_path / "a") == shard_bytes(tmp_path / "b")
    assert (tmp_path / "b" / "shard-00000.h5").stat().st_mtime_ns == kept


def test_ha_data_generate_and_graph_build_take_the_executor_flags(tmp_path, capsys):
    from ha_lab.cli import main

    common = ["data", "generate", "--env", "block-rearrange", "--episodes", "4",
              "--shard-size", "2", "--no-progress"]
    assert main(common + ["--out", str(tmp_path / "a")]) == 0
    assert main(common + ["--workers", "2", "--out", str(tmp_path / "b")]) == 0
    assert shard_bytes(tmp_path / "a") == shard_bytes(tmp_path / "b")
    for workers in ("1", "2"):
        assert main(["graph", "build", "--env", "block-rearrange", "--data", str(tmp_path / "a"),
                     "--entities", "oracle", "--workers", workers, "--clusters", "8",
                     "--out", str(tmp_path / f"g{workers}")]) == 0
    assert ((tmp_path / "g1" / "graph.npz").read_bytes()
            == (tmp_path / "g2" / "graph.npz").read_bytes())


def test_the_dslate_encoding_pass_gives_the_same_entities_on_the_pool(pool, tmp_path):
    import numpy as np

    from ha_lab.eval.entity_sources import dataset_chunks
    from ha_sim_bridge.dataset import OfflineDataset, generate

    ds = generate("block-rearrange", tmp_path / "d", episodes=5, shard_size=5, progress=False)
    here = list(dataset_chunks(ds, "dslate", chunk_episodes=2, progress=False,
                               executor=InProcess())())
    there = list(dataset_chunks(OfflineDataset(ds.root), "dslate", chunk_episodes=2,
                                progress=False, executor=pool)())
    assert len(here) == len(there) == 3
    for a, b in zip(here, there):
        for key in ("z", "s", "attn"):
            assert np.array_equal(getattr(a.entities, key), getattr(b.entities, key))
        assert np.array_equal(a.actions, b.actions)


@pytest.mark.parametrize("kind, extra", [("ray", "ray"), ("slurm", "submitit")])
def test_a_missing_extra_is_one_line_naming_what_to_install(kind, extra, monkeypatch, tmp_path,
                                                             capsys):
    from ha_lab.cli import main

    monkeypatch.setitem(sys.modules, extra, None)  # import fails as where it is not installed
    rc = main(KILLED_EVAL + ["--executor", kind, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    name = "Ray" if kind == "ray" else "submitit"
    assert rc == 2 and err == [f"ha eval: error: --executor {kind} needs {name}: pip install "
                               f"'src/ha_lab[{kind}]' (or pip install {extra})"]
    with pytest.raises(Exception, match=rf"pip install 'src/ha_lab\[{kind}\]'"):
        make_executor(ExecutorConfig(executor=kind), 2)


def test_ray_and_submitit_are_extras_that_the_base_install_never_imports():
    import ast
    import subprocess
    from pathlib import Path

    setup = ast.parse((Path(__file__).parents[2] / "src" / "ha_lab" / "setup.py").read_text())
    kw = {k.arg: ast.literal_eval(k.value) for node in ast.walk(setup)
          if isinstance(node, ast.Call) for k in node.keywords
          if k.arg in ("install_requires", "extras_require")}
    assert not [r for r in kw["install_requires"] if r.startswith(("ray", "submitit"))]
    assert kw["extras_require"]["ray"][0].startswith("ray")
    assert kw["extras_require"]["slurm"][0].startswith("submitit")
    code = ("import sys; from ha_lab.cli import build_parser; build_parser(); "
            "import ha_lab.executors, ha_lab.eval.harness; "
            "print(sorted(m for m in ('ray', 'submitit') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "[]", done.stderr[-2000:]
