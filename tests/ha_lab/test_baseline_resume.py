"""A killed BC / IQL training run, rerun with the same command, goes on where it stopped and ends
byte for byte where a run that never stopped ends: every generator it draws from is restored
(numpy's global one, the hindsight goal picker's, torch's, Python's), with every module and
optimiser; its log keeps its header and the rows up to the checkpoint (issue 40, item 5;
ha_lab.baselines.resume)."""
import json
import random
import zipfile

import numpy as np
import pytest
import torch

import ha_lab.baselines.offline_rl as offline_rl
from ha_lab.baselines import resume
from ha_lab.baselines.offline_rl import OfflineRLConfig, train
from ha_lab.baselines.relabel import HindsightGoalPicker

LOW = np.array([-0.2, -0.2, 0.0, -0.4, -0.4, -0.08], np.float32)
HIGH = np.array([0.2, 0.2, 0.08, 0.4, 0.4, 0.08], np.float32)
STEPS = 14  # 10 steps after the step-4 checkpoint (the 0.003 / 0.011 drift)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _videos(e=4, t=4, size=40):
    rng = np.random.default_rng(0)
    return (rng.integers(0, 256, size=(e, t, size, size, 3), dtype=np.uint8),
            rng.uniform(LOW, HIGH, size=(e, t - 1, 6)).astype(np.float32))


def _run(method, out, **kw):
    images, actions = _videos()
    cfg = OfflineRLConfig(method=method, batch_size=4, feature_size=16)
    return train(cfg, images, actions, LOW, HIGH, STEPS, out=out, save_every=4, log_every=5,
                 full=True, progress=False, **kw)


def _killed(monkeypatch, out, method, before_save: int | None = None,
            after_save: int | None = None) -> None:
    """A run killed right after its ``after_save``-th checkpoint, or in the middle of its
    ``before_save``-th (its resume file written, config.json and policy.pt not yet)."""
    real, calls = offline_rl.save_checkpoint, []

    def dies(*a, **k):
        calls.append(1)
        if len(calls) == before_save:
            raise KeyboardInterrupt
        real(*a, **k)
        if len(calls) == after_save:
            raise KeyboardInterrupt

    monkeypatch.setattr(offline_rl, "save_checkpoint", dies)
    with pytest.raises(KeyboardInterrupt):
        _run(method, out)
    monkeypatch.setattr(offline_rl, "save_checkpoint", real)


def _losses(out):
    """log.csv without its wall-clock column."""
    rows = [line.split(",") for line in (out / "log.csv").read_text().splitlines()]
    return [row[:1] + row[2:] for row in rows]


@pytest.fixture(scope="module")
def unbroken(tmp_path_factory, one_torch_thread):
    """Each method's run that never stopped (and a second one: the same bytes)."""
    root = tmp_path_factory.mktemp("unbroken")
    for method in ("bc", "iql"):
        _run(method, root / method)
        _run(method, root / f"{method}-again")
    return root


@pytest.mark.parametrize("method", ["bc", "iql"])
def test_a_killed_run_resumes_to_the_bytes_of_an_unbroken_one(method, unbroken, tmp_path,
                                                              monkeypatch):
    whole = unbroken / method
    for name in ("policy.pt", "model.pt"):  # two unbroken runs agree byte for byte
        assert (whole / name).read_bytes() == (unbroken / f"{method}-again" / name).read_bytes()
    cut = tmp_path / "cut"
    _killed(monkeypatch, cut, method, after_save=1)  # at step 4, before any log row
    assert json.loads((cut / "config.json").read_text())["train"]["steps"] == 4
    assert (cut / resume.FILE).exists() and (cut / "log.csv").read_text() == ""
    np.random.seed(123)  # whatever the caller's generators hold, the run's own are restored
    torch.manual_seed(123)
    random.seed(123)
    _run(method, cut)
    # model.pt: every module and optimiser (IQL's target critics, Adam's moments)
    for name in ("policy.pt", "model.pt"):
        assert (cut / name).read_bytes() == (whole / name).read_bytes(), name
    meta = json.loads((cut / "config.json").read_text())["train"]
    assert meta["steps"] == STEPS and meta["resumed_at"] == [4]
    assert not (cut / resume.FILE).exists()  # finished: nothing left to resume
    # the header the killed run never wrote, then the unbroken run's losses row for row
    assert _losses(cut) == _losses(whole) and _losses(cut)[0][0] == "step"
    assert [row[0] for row in _losses(cut)[1:]] == ["5", "10", "14"]


def test_a_run_killed_between_its_resume_file_and_its_checkpoint_resumes_from_the_file(
        unbroken, tmp_path, monkeypatch):
    """The resume file names its own step: config.json still says 4, the file 8; the rows
    logged after step 8 (none here) would be dropped, those up to it kept."""
    cut = tmp_path / "cut"
    _killed(monkeypatch, cut, "iql", before_save=2)
    assert json.loads((cut / "config.json").read_text())["train"]["steps"] == 4
    assert [row[0] for row in _losses(cut)] == ["step", "5"]
    _run("iql", cut)
    assert (cut / "model.pt").read_bytes() == (unbroken / "iql" / "model.pt").read_bytes()
    assert json.loads((cut / "config.json").read_text())["train"]["resumed_at"] == [8]
    assert _losses(cut) == _losses(unbroken / "iql")


def test_rows_logged_after_the_checkpoint_are_dropped_on_resume(tmp_path):
    log = tmp_path / "log.csv"
    log.write_text("step,wall_s,loss\n5,0.1,0.5\n10,0.2,0.4\n")
    assert offline_rl._kept_log(log, 8) == ["loss"]
    assert log.read_text() == "step,wall_s,loss\n5,0.1,0.5\n"
    assert offline_rl._kept_log(log, 0) is None and log.read_text() == ""  # a fresh run


def test_a_different_config_or_a_finished_run_starts_afresh(tmp_path, capsys):
    images, actions = _videos()
    cfg = OfflineRLConfig(method="bc", batch_size=4, feature_size=16)
    train(cfg, images, actions, LOW, HIGH, 2, out=tmp_path, save_every=2, progress=False)
    train(cfg, images, actions, LOW, HIGH, 4, out=tmp_path, save_every=2, progress=False)
    assert "resuming" not in capsys.readouterr().out  # the 2-step run had finished
    assert "resumed_at" not in json.loads((tmp_path / "config.json").read_text())["train"]


def _algo(cfg):
    algo = offline_rl.build_algo(cfg, LOW, HIGH)
    algo.create_impl((6, 40, 40), 6)
    return algo


def test_every_generator_comes_back_exactly(tmp_path):
    cfg = OfflineRLConfig(method="bc", batch_size=4, feature_size=16)
    algo, picker = _algo(cfg), HindsightGoalPicker(5)
    np.random.seed(7)
    torch.manual_seed(7)
    random.seed(7)
    picker.goal_index(0, 9)
    resume.save(algo, cfg, 1, picker, tmp_path)

    def draws():
        return (np.random.random(5).tolist(), torch.rand(5).tolist(), random.random(),
                [picker.goal_index(0, 9) for _ in range(8)])

    want = draws()
    np.random.seed(8)
    torch.manual_seed(8)
    random.seed(8)
    picker = HindsightGoalPicker(6)  # the rerun's, seeded afresh
    assert resume.restore(algo, cfg, picker, tmp_path, steps=2) == (1, {})
    assert draws() == want
    assert resume.restore(algo, cfg, picker, tmp_path, steps=1) == (0, {})  # nothing left to do
    wider = OfflineRLConfig(method="bc", batch_size=8, feature_size=16)
    assert resume.restore(algo, wider, picker, tmp_path, steps=2) == (0, {})  # another config


# ---- damaged resume files: refused in one line naming the file, nothing resumed ----------------
def _flip(data: bytes) -> bytes:
    middle = bytearray(data)
    start = len(middle) // 2
    middle[start:start + 256] = bytes(b ^ 0xFF for b in middle[start:start + 256])
    return bytes(middle)


def _zip_bomb(path, good: bytes) -> None:
    path.write_bytes(good)
    with zipfile.ZipFile(path, "a") as archive:  # 3.7 GB would take a while: 256 MiB of zeros
        archive.writestr("archive/data/bomb", bytes(256 << 20), zipfile.ZIP_DEFLATED)


def _state(cfg, algo, picker, **change):
    state = {"format": resume.FORMAT, "step": 1, "config": resume._config_text(cfg),
             "modules": {k: m.state_dict() for k, m in resume.modules(algo).items()},
             "generators": resume.generator_state(picker), "running": "{}"}
    return state | change


DAMAGE = {
    "empty": (lambda p, good, s: p.write_bytes(b""), "is empty"),
    "half": (lambda p, good, s: p.write_bytes(good[: len(good) // 2]), "is corrupt"),
    "last 100 bytes missing": (lambda p, good, s: p.write_bytes(good[:-100]), "is corrupt"),
    "256 flipped bytes": (lambda p, good, s: p.write_bytes(_flip(good)), "CRC-32"),
    "not a zip": (lambda p, good, s: p.write_bytes(b"PK\x03\x04" + bytes(300)), "corrupt"),
    "zip bomb": (lambda p, good, s: _zip_bomb(p, good), "refused before inflating it"),
    "pickled object": (lambda p, good, s: torch.save({"x": zipfile.ZipInfo("x")}, p),
                       "holds objects other than tensors"),
    "a list": (lambda p, good, s: torch.save([torch.ones(2)], p), "does not hold a state dict"),
    "d3rlpy's own format": (lambda p, good, s: torch.save(s["modules"], p),
                            f"is not a resume state of format {resume.FORMAT}"),
    "a text step": (lambda p, good, s: torch.save(s | {"step": "1"}, p),
                    "is not a resume state: its step or config has the wrong type"),
    "no modules": (lambda p, good, s: torch.save(s | {"modules": {}}, p),
                   "does not hold a resume state of this run's bc: it holds no state dict of"),
    "another width": (lambda p, good, s: torch.save(s | {"modules": _state(
        OfflineRLConfig(method="bc", batch_size=4, feature_size=8),
        _algo(OfflineRLConfig(method="bc", batch_size=4, feature_size=8)),
        HindsightGoalPicker())["modules"]}, p), "size mismatch"),
    "no optimiser": (lambda p, good, s: torch.save(s | {"modules": s["modules"] | {
        "optim": {"lr_scheduler": None}}}, p), "'optim' holds no optimiser state"),
    "a picker of another kind": (lambda p, good, s: torch.save(s | {"generators": s[
        "generators"] | {"picker": json.dumps({"bit_generator": "MT19937"})}}, p),
        "state must be for a PCG64 RNG"),
    "loss sums of text": (lambda p, good, s: torch.save(s | {"running": json.dumps(
        {"sums": {"loss": "x"}, "count": 1})}, p), "running loss sums are not"),
    "a directory": (lambda p, good, s: (p.unlink(), p.mkdir()), "is not a file"),
}


@pytest.mark.parametrize("kind", DAMAGE)
def test_a_damaged_resume_file_is_refused_in_one_line_naming_it(kind, tmp_path):
    cfg = OfflineRLConfig(method="bc", batch_size=4, feature_size=16)
    algo, picker = _algo(cfg), HindsightGoalPicker()
    resume.save(algo, cfg, 1, picker, tmp_path)
    path = tmp_path / resume.FILE
    damage, says = DAMAGE[kind]
    damage(path, path.read_bytes(), _state(cfg, algo, picker))
    before = {k: v.clone() for k, v in offline_rl._policy_module(algo).state_dict().items()}
    with pytest.raises(resume.ResumeError) as err:
        resume.restore(algo, cfg, picker, tmp_path, steps=2)
    message = str(err.value)
    assert str(path) in message and says in message, message
    assert "\n" not in message and "weights_only" not in message and "trust" not in message
    assert message.endswith("delete it to start the run afresh")
    if kind not in ("another width", "no optimiser", "a picker of another kind"):
        after = offline_rl._policy_module(algo).state_dict()  # refused before loading any
        assert all(torch.equal(before[k], after[k]) for k in before)


def test_a_zip_bomb_is_refused_before_torch_reads_it(tmp_path, monkeypatch):
    cfg = OfflineRLConfig(method="bc", batch_size=4, feature_size=16)
    algo, picker = _algo(cfg), HindsightGoalPicker()
    resume.save(algo, cfg, 1, picker, tmp_path)
    _zip_bomb(tmp_path / resume.FILE, (tmp_path / resume.FILE).read_bytes())
    assert (tmp_path / resume.FILE).stat().st_size < 2 << 20  # 256 MiB inside

    def refuse(*a, **k):
        raise AssertionError("torch.load ran on a zip bomb")

    monkeypatch.setattr(torch, "load", refuse)
    with pytest.raises(resume.ResumeError, match="compressed entries"):
        resume.restore(algo, cfg, picker, tmp_path, steps=2)
