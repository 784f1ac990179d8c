"""ha train's budgets and numbers (issue 28): no zero budget, no non-finite float, a run dir that
never checkpointed starts over, a run killed before its first checkpoint logs each step once."""
import csv

import pytest

from ha_msgs_py.errors import UsageError
from ha_perception.training.config import TrainConfig
from ha_perception.training.trainer import Trainer

from tiny_models import train_tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _cli(capsys, *args):
    from ha_lab import cli

    with pytest.raises(SystemExit) as exit_:
        cli.main(["train", "--env", "block-rearrange", *map(str, args)])
    return exit_.value.code, capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.parametrize("flag, value, says", [
    ("--lr", "nan", "argument --lr: must be a finite number, got 'nan'"),
    ("--grad-clip", "inf", "argument --grad-clip: must be a finite number, got 'inf'"),
    ("--steps", "0", "argument --steps: steps must be in [1, 1000000000000], got 0"),
    ("--epochs", "0", "argument --epochs: epochs must be in [1, 1000000000], got 0"),
])
def test_a_zero_budget_or_a_non_finite_float_is_one_line_and_leaves_no_run_dir(
        dataset, tmp_path, capsys, flag, value, says):
    code, line = _cli(capsys, "--data", dataset, "--out", tmp_path / "run", flag, value)
    assert code == 2 and line == f"ha train: error: {says}"
    assert not (tmp_path / "run").exists()


def test_the_config_refuses_them_too_before_anything_is_written(dataset, tmp_path):
    for bad, says in (({"lr": float("nan")}, "lr must be a finite number, got nan"),
                      ({"steps": 0}, "steps must be in [1, 1000000000000], got 0"),
                      ({"minutes": 0.0}, "minutes must be > 0, got 0.0")):
        with pytest.raises(UsageError) as err:
            TrainConfig(**bad)
        assert str(err.value) == says
    with pytest.raises(UsageError, match="^lr must be a finite number"):
        train_tiny(dataset, tmp_path / "nan", 2, lr=float("nan"))
    assert not (tmp_path / "nan").exists()


def test_a_run_dir_that_never_checkpointed_takes_a_corrected_configuration(dataset, tmp_path,
                                                                           monkeypatch):
    original = Trainer._train_step

    def fails_at_once(self):
        raise KeyboardInterrupt  # e.g. a diverged lr found at the first step

    monkeypatch.setattr(Trainer, "_train_step", fails_at_once)
    with pytest.raises(KeyboardInterrupt):
        train_tiny(dataset, tmp_path / "run", 2, lr=1.0)
    assert (tmp_path / "run" / "config.json").exists()
    assert not (tmp_path / "run" / "checkpoint.pt").exists()
    monkeypatch.setattr(Trainer, "_train_step", original)
    # not "holds a run with another configuration"
    train_tiny(dataset, tmp_path / "run", 2, lr=1e-3)
    assert (tmp_path / "run" / "checkpoint.pt").exists()


def test_a_run_killed_before_its_first_checkpoint_logs_each_step_once(dataset, tmp_path,
                                                                      monkeypatch):
    original = Trainer._train_step

    def dies_at_step_1(self):
        if self.step == 1:
            raise KeyboardInterrupt  # after the step-0 evaluation, before any checkpoint
        return original(self)

    monkeypatch.setattr(Trainer, "_train_step", dies_at_step_1)
    with pytest.raises(KeyboardInterrupt):
        train_tiny(dataset, tmp_path / "cut", 4)
    run = tmp_path / "cut"
    assert not (run / "checkpoint.pt").exists()
    assert [r["step"] for r in csv.DictReader((run / "metrics.csv").open())] == ["0"]
    monkeypatch.setattr(Trainer, "_train_step", original)
    train_tiny(dataset, run, 4)
    steps = [int(r["step"]) for r in csv.DictReader((run / "metrics.csv").open())]
    assert steps == [0, 2, 4]
    logged = [ln.split()[0] for ln in (run / "train.log").read_text().splitlines()]
    assert logged == ["step=0", "step=2", "step=4"]


def test_a_full_disk_while_logging_names_the_log_file(tmp_path, monkeypatch):
    import errno
    import pathlib

    from ha_perception.training.runlog import RunLog

    log = RunLog(tmp_path, 0)
    real_open = pathlib.Path.open

    class Full:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, text):
            raise OSError(errno.ENOSPC, "No space left on device")  # as write(2) says it

    monkeypatch.setattr(pathlib.Path, "open",
                        lambda self, *a, **k: Full(real_open(self, *a, **k)))
    with pytest.raises(OSError) as err:
        log.append({"step": 3})
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(tmp_path / "metrics.csv")
    with pytest.raises(OSError) as err:
        log.message("hello")
    assert err.value.filename == str(tmp_path / "train.log")
