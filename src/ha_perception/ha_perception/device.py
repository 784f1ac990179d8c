"""Where dSLATE runs: ``--device auto | cpu | cuda | cuda:N`` and the DDP backend that goes with
it.

``auto`` takes CUDA when torch sees a GPU (``cuda:LOCAL_RANK`` under torchrun), else the CPU.
Asking for a device this machine does not have is an error that says so in one line. Checkpoints
stay device-free: they hold CPU tensors (:func:`to_cpu`) and load onto any device.
"""
from __future__ import annotations

import os

import torch

from ha_msgs_py.errors import UsageError

__all__ = ["DEVICES", "PRECISIONS", "resolve_device", "ddp_backend", "autocast_dtype", "to_cpu"]

DEVICES = ("auto", "cpu", "cuda", "cuda:N")
#: autocast choices (:func:`autocast_dtype`; TrainConfig.precision)
PRECISIONS = ("auto", "fp32", "bf16")


def resolve_device(spec: str = "auto", local_rank: int | None = None) -> torch.device:
    """The torch device of ``spec``; UsageError for an unknown or unavailable one.

    Under torchrun (``LOCAL_RANK`` set) ``auto`` and ``cuda`` take this rank's GPU.
    """
    spec = str(spec).strip().lower()
    rank = int(os.environ.get("LOCAL_RANK", "0")) if local_rank is None else int(local_rank)
    if spec == "auto":
        spec = "cuda" if torch.cuda.is_available() else "cpu"
    if spec == "cpu":
        return torch.device("cpu")
    if spec == "cuda" or spec.startswith("cuda:"):
        if not torch.cuda.is_available():
            build = ("a CPU-only build" if torch.version.cuda is None
                     else f"CUDA {torch.version.cuda}")
            raise UsageError(f"--device {spec}: CUDA is not available here (torch "
                             f"{torch.__version__}, {build})")
        index = rank if spec == "cuda" else _index(spec)
        count = torch.cuda.device_count()
        if not 0 <= index < count:
            raise UsageError(f"--device {spec}: this host has {count} GPU(s), "
                             f"cuda:0..cuda:{count - 1}")
        return torch.device("cuda", index)
    raise UsageError(f"--device {spec!r}: choose auto, cpu, cuda or cuda:N")


def _index(spec: str) -> int:
    try:
        return int(spec.split(":", 1)[1])
    except ValueError:
        raise UsageError(f"--device {spec!r}: the GPU index must be a number (cuda:0, cuda:1, "
                         f"...)") from None


def ddp_backend(device: torch.device) -> str:
    """NCCL for CUDA tensors, gloo for CPU ones: the backend follows the device the model is on."""
    return "nccl" if device.type == "cuda" else "gloo"


def autocast_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of ``precision`` on ``device`` (None: plain fp32).

    ``auto`` is bf16 on CUDA and fp32 on the CPU (bf16 autocast was not faster on this CPU);
    slot attention and the softmaxes stay in fp32 either way (they disable autocast themselves).
    """
    if precision not in PRECISIONS:
        raise UsageError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "fp32" or (precision == "auto" and device.type != "cuda"):
        return None
    return torch.bfloat16


def to_cpu(obj):
    """A (nested) state dict with every tensor moved to the CPU: what a checkpoint holds."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_cpu(v) for v in obj)
    return obj
