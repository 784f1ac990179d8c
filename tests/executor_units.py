"""Units of work for the executor tests, importable by every worker (a spawned process, a Ray
worker, a submitit job: the tests put this folder on their path), and the checks the executor
test modules share."""
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from ha_msgs_py.errors import UsageError

HERE = Path(__file__).resolve().parent


def square(item: int) -> int:
    return item * item


def flaky(item: tuple[str, int]) -> int:
    """Fails the first time it runs for ``item`` (a marker file says it ran), then squares."""
    marker, value = item
    if not os.path.exists(marker):
        Path(marker).write_text("ran")
        raise RuntimeError(f"first try of {value} fails")
    return value * value


def torch_threads(item: int) -> int:
    import torch

    return torch.get_num_threads()


def fails_on_three(item: int) -> int:
    if item == 3:
        raise ValueError(f"boom {item}")
    return item


def refuses_three(item: int) -> int:
    if item == 3:
        raise UsageError(f"bad input {item}")
    return item


def dies_on_three(item: int) -> int:
    """Unit 3 takes its worker process down with it."""
    if item == 3:
        os._exit(7)
    return item


def dies_on_three_beside_slow_ones(item: int) -> int:
    """Unit 3 takes its worker down at once; the others take a second, so that one of them is
    still running beside it (on a shared pool, taken down with it)."""
    if item == 3:
        os._exit(7)
    time.sleep(1.0)
    return item


def on_path(env: dict | None = None) -> dict:
    """``env`` (default os.environ) with this folder on PYTHONPATH, for workers that start
    fresh interpreters (Ray, submitit)."""
    env = dict(os.environ if env is None else env)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(HERE), env.get("PYTHONPATH")) if p)
    return env


# ---- what every executor must give ---------------------------------------------------------
def check_runs_units(executor, tmp_path) -> None:
    """Every value, a flaky unit retried once, a failing unit named after the others are kept."""
    import pytest

    from ha_lab.executors import UnitFailed, run_units

    tmp_path.mkdir(parents=True, exist_ok=True)
    names = [f"u{i}" for i in range(6)]
    got = dict(run_units(executor, square, list(range(6)), names, desc="t", progress=False))
    assert got == {i: i * i for i in range(6)}
    items = [(str(tmp_path / f"m{i}"), i) for i in range(4)]
    assert dict(run_units(executor, flaky, items, names[:4], desc="t",
                          progress=False)) == {0: 0, 1: 1, 2: 4, 3: 9}
    kept = {}
    with pytest.raises(UnitFailed) as failed:
        for i, value in run_units(executor, fails_on_three, list(range(6)), names, desc="t",
                                  progress=False):
            kept[i] = value
    assert kept == {0: 0, 1: 1, 2: 2, 4: 4, 5: 5}  # every other unit finished and was handed on
    message = str(failed.value)
    assert f"unit u3 failed twice on the {executor.name} executor" in message
    assert message.endswith(": ValueError: boom 3") and "last on worker" in message
    assert "\n" not in message


def eval_rows(executor, **config) -> list[dict]:
    """The provenance-free rows of a small oracle HA eval with action noise on ``executor``."""
    from ha_lab.eval.config import EvalConfig
    from ha_lab.eval.harness import evaluate
    from ha_lab.eval.methods import MethodSpec
    from ha_lab.eval.rows import measurement

    spec = MethodSpec("ha", "block-rearrange", options={"control": {"sample": "categorical"}})
    cfg = EvalConfig(**({"objects": (4, 6), "episodes": 3, "seeds": 2, "unit_episodes": 2,
                         "action_noise": 0.02, "progress": False,
                         "workers": executor.workers} | config))
    rows = evaluate(spec, cfg, executor=executor)
    assert {r["executor"] for r in rows} == {executor.name}
    return json.loads(json.dumps([measurement(r) for r in rows]))


def shard_bytes(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(root.glob("shard-*.h5"))}


def generate_with(executor, out: Path, **kw):
    """``ha_sim_bridge.dataset.generate`` of a small block-rearrange dataset, its shards made on
    ``executor``."""
    from ha_lab.executors import run_units
    from ha_sim_bridge.dataset import generate

    def map_shards(make, indices):
        for j, data in run_units(executor, make, indices, [str(i) for i in indices], desc="d",
                                 progress=False):
            yield indices[j], data

    return generate("block-rearrange", out, **({"episodes": 6, "shard_size": 2,
                                                "progress": False} | kw),
                    map_shards=map_shards)


class Counting:
    """An executor that counts the units it is given."""

    def __init__(self, inner) -> None:
        self.inner, self.units = inner, 0
        self.name, self.workers, self.threads = inner.name, inner.workers, inner.threads

    def map(self, fn, items):
        self.units += len(items)
        return self.inner.map(fn, items)

    def close(self) -> None:
        self.inner.close()


KILLED_EVAL = ["eval", "--env", "block-rearrange", "--method", "ha", "--objects", "4", "5",
               "--episodes", "4", "--seeds", "2", "--unit-episodes", "2", "--no-progress"]


def killed_after(units: int, argv: list[str]) -> subprocess.CompletedProcess:
    """``ha`` in a process that dies (``os._exit``, as under SIGKILL) as it starts unit
    ``units + 1`` (on the in-process executor: the driver itself dies)."""
    code = textwrap.dedent(f"""
        import os, sys
        from ha_lab.cli import main
        from ha_lab.eval import harness
        real, started = harness.run_unit, []
        def run_unit(job, unit):
            started.append(unit)
            if len(started) > {units}:
                os._exit(137)
            return real(job, unit)
        harness.run_unit = run_unit
        sys.exit(main({argv!r}))
        """)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)


def resume_killed_eval(tmp_path, executor, monkeypatch) -> None:
    """Kill an eval after 3 of its 8 units, resume it on ``executor``: only the other 5 run,
    the rows are an uninterrupted run's, and the kept units go once the results are written."""
    from ha_lab.cli import execution, main
    from ha_lab.eval.rows import measurement

    out = tmp_path / "killed"
    done = killed_after(3, KILLED_EVAL + ["--workers", "1", "--out", str(out)])
    assert done.returncode == 137, done.stderr[-2000:]
    assert len(list((out / ".units").glob("*/n*.json"))) == 3  # nothing of the killed unit
    assert not (out / "results.json").exists()
    counting = Counting(executor)
    monkeypatch.setattr(execution, "executor_from", lambda args, workers: counting)
    assert main(KILLED_EVAL + ["--workers", str(executor.workers), "--out", str(out)]) == 0
    monkeypatch.undo()
    assert counting.units == 5 and not (out / ".units").exists()
    assert main(KILLED_EVAL + ["--workers", "1", "--out", str(tmp_path / "whole")]) == 0
    rows = [json.loads((d / "results.json").read_text()) for d in (out, tmp_path / "whole")]
    assert [measurement(r) for r in rows[0]] == [measurement(r) for r in rows[1]]
