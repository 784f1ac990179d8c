"""The ray executor on an in-process Ray instance of 2 CPUs: the same eval rows, shards and
dSLATE entities as the process pool, a failed unit retried once and then named, a unit whose
worker dies named, and a killed eval resumed on Ray."""
import os

import pytest

pytest.importorskip("ray", reason="the ray extra is not installed: pip install "
                                  "'src/ha_lab[ray]' (scripts/test.sh installs it)")

from executor_units import (  # noqa: E402
    check_runs_units,
    dies_on_three,
    eval_rows,
    generate_with,
    on_path,
    resume_killed_eval,
    shard_bytes,
)

from ha_lab.executors import UnitFailed, run_units  # noqa: E402
from ha_lab.executors.local import InProcess  # noqa: E402
from ha_lab.executors.ray_cluster import RayExecutor  # noqa: E402


@pytest.fixture(scope="module")
def ray_executor():
    import ray

    before = dict(os.environ)
    os.environ.update(on_path())  # the workers import this folder's units
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             logging_level="ERROR")
    try:
        yield RayExecutor(2)
    finally:
        ray.shutdown()
        os.environ.clear()
        os.environ.update(before)


def test_ray_runs_every_unit_retries_once_and_names_a_failing_one(ray_executor, tmp_path):
    check_runs_units(ray_executor, tmp_path)


def test_a_unit_whose_ray_worker_dies_is_named(ray_executor):
    with pytest.raises(UnitFailed, match=r"unit u3 failed twice on the ray executor; last on "
                                         r"worker ray task [0-9a-f]+: .*"):
        list(run_units(ray_executor, dies_on_three, list(range(5)),
                       [f"u{i}" for i in range(5)], desc="t", progress=False))


def test_ray_gives_the_rows_and_shards_of_the_process_executor(ray_executor, tmp_path):
    from ha_sim_bridge.dataset import generate

    assert eval_rows(ray_executor) == eval_rows(InProcess())
    generate("block-rearrange", tmp_path / "a", episodes=6, shard_size=2, progress=False)
    generate_with(ray_executor, tmp_path / "b")
    assert shard_bytes(tmp_path / "a") == shard_bytes(tmp_path / "b")


def test_ray_encodes_the_same_dslate_entities(ray_executor, tmp_path):
    import numpy as np

    from ha_lab.eval.entity_sources import dataset_chunks
    from ha_sim_bridge.dataset import generate

    ds = generate("block-rearrange", tmp_path / "d", episodes=4, shard_size=4, progress=False)
    here, there = (list(dataset_chunks(ds, "dslate", chunk_episodes=2, progress=False,
                                       executor=e)()) for e in (InProcess(), ray_executor))
    assert len(here) == len(there) == 2
    assert all(np.array_equal(getattr(a.entities, k), getattr(b.entities, k))
               for a, b in zip(here, there) for k in ("z", "s", "attn"))


def test_a_killed_eval_resumes_on_ray(ray_executor, tmp_path, monkeypatch):
    resume_killed_eval(tmp_path, ray_executor, monkeypatch)


def test_ha_sweep_runs_on_ray_and_gives_the_process_executors_rows(ray_executor, tmp_path):
    from ha_lab.cli import main
    from ha_lab.eval.report import read_results
    from ha_lab.eval.rows import measurement

    argv = ["sweep", "--env", "block-rearrange", "--objects", "4", "--episodes", "2",
            "--seeds", "2", "--unit-episodes", "1", "--option", "action_noise=0,0.05",
            "--no-progress"]
    assert main(argv + ["--workers", "1", "--out", str(tmp_path / "p")]) == 0
    assert main(argv + ["--workers", "2", "--executor", "ray", "--out", str(tmp_path / "r")]) == 0
    rows = [read_results(tmp_path / d / "results.json") for d in ("p", "r")]
    assert {r["executor"] for r in rows[1]} == {"ray"}
    assert [measurement(r) for r in rows[0]] == [measurement(r) for r in rows[1]]
