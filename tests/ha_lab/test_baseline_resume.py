"""A killed BC / IQL training run, rerun with the same command, goes on where it stopped: the same
batches from the restored generators, the same weights and optimiser state, so that it ends where
a run that never stopped ends (up to float rounding: a rebuilt model's first forward may sum in
another order, and Adam amplifies that on near-zero gradients) (ha_lab.baselines.resume)."""
import json

import numpy as np
import pytest
import torch

import ha_lab.baselines.offline_rl as offline_rl
from ha_lab.baselines.offline_rl import OfflineRLConfig, train

LOW = np.array([-0.2, -0.2, 0.0, -0.4, -0.4, -0.08], np.float32)
HIGH = np.array([0.2, 0.2, 0.08, 0.4, 0.4, 0.08], np.float32)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _videos(e=4, t=4, size=64):
    rng = np.random.default_rng(0)
    return (rng.integers(0, 256, size=(e, t, size, size, 3), dtype=np.uint8),
            rng.uniform(LOW, HIGH, size=(e, t - 1, 6)).astype(np.float32))


def _weights(out):
    return torch.load(out / "policy.pt", weights_only=True)


@pytest.mark.parametrize("method", ["bc", "iql"])
def test_a_killed_run_resumes_to_the_weights_of_an_unbroken_one(method, tmp_path, monkeypatch):
    images, actions = _videos()
    cfg = OfflineRLConfig(method=method, batch_size=4, feature_size=16)
    args = (cfg, images, actions, LOW, HIGH, 6)
    train(*args, out=tmp_path / "whole", save_every=2, log_every=1, progress=False)

    real = offline_rl.save_checkpoint
    calls = []

    def dies_after_the_second_save(*a, **k):
        real(*a, **k)
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # killed right after the step-4 checkpoint

    monkeypatch.setattr(offline_rl, "save_checkpoint", dies_after_the_second_save)
    with pytest.raises(KeyboardInterrupt):
        train(*args, out=tmp_path / "broken", save_every=2, log_every=1, progress=False)
    monkeypatch.setattr(offline_rl, "save_checkpoint", real)
    broken = tmp_path / "broken"
    assert json.loads((broken / "config.json").read_text())["train"]["steps"] == 4
    assert (broken / "resume.pt").exists() and (broken / "resume-rng.npz").exists()

    np.random.seed(123)  # whatever the caller's generators hold, the run's own are restored
    torch.manual_seed(123)
    train(*args, out=broken, save_every=2, log_every=1, progress=False)
    whole, resumed = _weights(tmp_path / "whole"), _weights(broken)
    assert whole.keys() == resumed.keys()
    for name in whole:
        torch.testing.assert_close(resumed[name], whole[name], rtol=0, atol=2e-3)
    meta = json.loads((broken / "config.json").read_text())["train"]
    assert meta["steps"] == 6 and meta["resumed_at"] == [4]
    assert not (broken / "resume.pt").exists()  # finished: nothing left to resume
    steps = [int(row.split(",")[0]) for row in (broken / "log.csv").read_text().splitlines()[1:]]
    assert steps == [1, 2, 3, 4, 5, 6]


def test_a_different_config_or_a_finished_run_starts_afresh(tmp_path, capsys):
    images, actions = _videos()
    cfg = OfflineRLConfig(method="bc", batch_size=4, feature_size=16)
    train(cfg, images, actions, LOW, HIGH, 2, out=tmp_path, save_every=2, progress=False)
    train(cfg, images, actions, LOW, HIGH, 4, out=tmp_path, save_every=2, progress=False)
    assert "resuming" not in capsys.readouterr().out  # the 2-step run had finished
    assert "resumed_at" not in json.loads((tmp_path / "config.json").read_text())["train"]


def test_the_generators_come_back_exactly(tmp_path):
    from ha_lab.baselines import resume

    cfg = OfflineRLConfig(method="bc", batch_size=4, feature_size=16)
    images, actions = _videos()
    train(cfg, images, actions, LOW, HIGH, 2, out=tmp_path, save_every=2, progress=False)
    meta = json.loads((tmp_path / "config.json").read_text())
    meta["train"]["steps"] = 1  # as if killed after step 1
    (tmp_path / "config.json").write_text(json.dumps(meta))
    algo = offline_rl.build_algo(cfg, LOW, HIGH)
    algo.create_impl((6, 64, 64), 6)
    np.random.seed(7)
    torch.manual_seed(7)
    resume.save(algo, tmp_path)
    want = np.random.random(5), torch.rand(5)
    np.random.seed(8)
    torch.manual_seed(8)
    assert resume.restore(algo, cfg, tmp_path, steps=2) == 1
    np.testing.assert_array_equal(np.random.random(5), want[0])
    torch.testing.assert_close(torch.rand(5), want[1], rtol=0, atol=0)
    assert resume.restore(algo, cfg, tmp_path, steps=1) == 0  # nothing left to do: a fresh run
    other = OfflineRLConfig(method="bc", batch_size=8, feature_size=16)
    assert resume.restore(algo, other, tmp_path, steps=2) == 0  # another config: a fresh run
