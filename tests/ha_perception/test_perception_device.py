"""Devices: --device auto|cpu|cuda|cuda:N, device-free checkpoints, and the DDP backend that
follows.

CPU only here; the CUDA paths run where a GPU is lent (scripts/train_paper_gpu.sh).
"""
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ha_msgs_py.errors import UsageError
from ha_perception import checkpoint as ckpt
from ha_perception.api import Perception
from ha_perception.device import autocast_dtype, ddp_backend, resolve_device

from tiny_models import train_tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")
HA = [str(Path(sys.executable).with_name("ha"))]


@pytest.mark.skipif(torch.cuda.is_available(), reason="auto means CUDA on this host")
def test_cpu_and_auto_train_bit_identically_on_a_cpu_only_host(dataset, tmp_path):
    train_tiny(dataset, tmp_path / "cpu", 3, device="cpu")
    train_tiny(dataset, tmp_path / "auto", 3, device="auto")
    a = torch.load(tmp_path / "cpu" / ckpt.WEIGHTS, weights_only=True)
    b = torch.load(tmp_path / "auto" / ckpt.WEIGHTS, weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_checkpoints_hold_cpu_tensors_and_load_on_the_cpu(dataset, tmp_path):
    train_tiny(dataset, tmp_path / "run", 3, device="auto")  # whatever device trained it
    state = torch.load(tmp_path / "run" / ckpt.TRAINING_STATE, weights_only=True)
    tensors = list(state["model"].values()) + [v for s in state["optimizer"]["state"].values()
                                               for v in s.values() if isinstance(v, torch.Tensor)]
    assert tensors and all(t.device.type == "cpu" for t in tensors)
    p = Perception.from_checkpoint(tmp_path / "run", device="cpu")
    assert p.device.type == "cpu" and p.model.device.type == "cpu"


def test_resume_on_another_device_setting_is_allowed(dataset, tmp_path):
    train_tiny(dataset, tmp_path / "run", 3, device="auto")
    train_tiny(dataset, tmp_path / "run", 4, device="cpu")
    assert torch.load(tmp_path / "run" / ckpt.TRAINING_STATE, weights_only=True)["step"] == 4


def _fake_gpus(monkeypatch, count: int) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: count > 0)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: count)


def test_unknown_or_unavailable_devices_say_so(monkeypatch):
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(UsageError, match="choose auto, cpu, cuda or cuda:N"):
        resolve_device("tpu")
    with pytest.raises(UsageError, match="must be a number"):
        resolve_device("cuda:x") if torch.cuda.is_available() else _fake_and(
            monkeypatch, 1, "cuda:x")
    _fake_gpus(monkeypatch, 0)
    for spec in ("cuda", "cuda:0"):
        with pytest.raises(UsageError, match="CUDA is not available here"):
            resolve_device(spec)
    assert resolve_device("auto") == torch.device("cpu")
    _fake_gpus(monkeypatch, 1)
    with pytest.raises(UsageError, match="this host has 1 GPU"):
        resolve_device("cuda:7")
    assert resolve_device("auto") == torch.device("cuda", 0) == resolve_device("cuda")
    assert resolve_device("cuda", local_rank=0) == torch.device("cuda", 0)


def _fake_and(monkeypatch, count, spec):
    _fake_gpus(monkeypatch, count)
    return resolve_device(spec)


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a host without CUDA")
def test_the_cli_refuses_cuda_on_a_cpu_only_host_in_one_line(dataset, tmp_path):
    out = subprocess.run(HA
                         + ["train", "--env", "block-rearrange", "--data", str(dataset), "--out",
                            str(tmp_path / "r"), "--steps", "1", "--device", "cuda",
                            "--no-progress"],
                         capture_output=True, text=True, timeout=300)
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert (out.returncode == 2
            and lines[-1].startswith("ha train: error: --device cuda: CUDA is not available"))
    assert not (tmp_path / "r").exists()


def test_the_ddp_backend_follows_the_device_not_the_host(monkeypatch):
    import torch.distributed as dist

    from ha_perception.training import train as train_module

    assert ddp_backend(torch.device("cpu")) == "gloo"
    assert ddp_backend(torch.device("cuda", 0)) == "nccl"
    seen = []
    _fake_gpus(monkeypatch, 2)  # a GPU host, but this run trains on the CPU
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setattr(dist, "is_initialized", lambda: False)
    monkeypatch.setattr(dist, "init_process_group", lambda backend, **kw: seen.append(backend))
    monkeypatch.setattr(dist, "get_rank", lambda: 0)
    assert train_module._distributed(torch.device("cpu")) == (0, 2, True)
    assert seen == ["gloo"]


def test_mixed_precision_only_on_cuda_by_default():
    assert autocast_dtype("auto", torch.device("cpu")) is None
    assert autocast_dtype("auto", torch.device("cuda", 0)) is torch.bfloat16
    assert autocast_dtype("fp32", torch.device("cuda", 0)) is None
    assert autocast_dtype("bf16", torch.device("cpu")) is torch.bfloat16
    with pytest.raises(UsageError):
        autocast_dtype("fp16", torch.device("cpu"))
