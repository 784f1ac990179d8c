"""The slurm executor through submitit without a cluster: its ``local`` backend (each unit a
subprocess of this machine) gives the process executor's eval rows and shards and resumes a
killed eval; its ``debug`` backend (this process) retries a failed unit once and names it."""
import pytest

pytest.importorskip("submitit", reason="the slurm extra is not installed: pip install "
                                       "'src/ha_lab[slurm]' (scripts/test.sh installs it)")

from executor_units import (  # noqa: E402
    check_runs_units,
    eval_rows,
    generate_with,
    on_path,
    resume_killed_eval,
    shard_bytes,
)

from ha_lab.executors.local import InProcess  # noqa: E402
from ha_lab.executors.slurm import SlurmExecutor  # noqa: E402


@pytest.fixture
def local(tmp_path, monkeypatch):
    for key, value in on_path().items():  # the job subprocesses import this folder's units
        monkeypatch.setenv(key, value)
    return SlurmExecutor(2, cluster="local", folder=str(tmp_path / "jobs"))


def test_submitit_debug_runs_every_unit_retries_once_and_names_a_failing_one(tmp_path):
    check_runs_units(SlurmExecutor(2, cluster="debug", folder=str(tmp_path / "jobs")),
                     tmp_path / "units")


def test_submitit_local_gives_the_rows_and_shards_of_the_process_executor(local, tmp_path):
    from ha_sim_bridge.dataset import generate

    assert eval_rows(local) == eval_rows(InProcess())
    generate("block-rearrange", tmp_path / "a", episodes=6, shard_size=2, progress=False)
    generate_with(local, tmp_path / "b")
    assert shard_bytes(tmp_path / "a") == shard_bytes(tmp_path / "b")
    # each unit ran as a submitit job: 8 eval units (2 counts x 2 seeds x 2 ranges), 3 shards
    assert len(list((tmp_path / "jobs").glob("*/*_log.out"))) == 8 + 3


def test_a_killed_eval_resumes_on_submitit(local, tmp_path, monkeypatch):
    resume_killed_eval(tmp_path, local, monkeypatch)


def test_the_job_array_path_runs_every_unit_in_one_array(local):
    from executor_units import square

    from ha_lab.executors import run_units

    local.array = True  # what --slurm-cluster slurm does (sbatch --array), on local jobs
    got = dict(run_units(local, square, list(range(5)), [f"u{i}" for i in range(5)], desc="t",
                         progress=False))
    assert got == {i: i * i for i in range(5)}
