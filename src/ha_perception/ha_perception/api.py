"""Inference API: images (or videos + actions) -> ``Entities(z, s, attn)`` (paper §2.1, Alg. 2
l.1).

Shapes (numpy in, numpy out):
    images  [B, H, W, 3] uint8                  independent images (e.g. current and goal)
    videos  [B, T, H, W, 3] uint8 with actions [B, T-1, 6]: the dynamics-conditioned filter (Eq. 1)
    result  Entities with z [B, (T,) K, Dz], s [B, (T,) K, Ds], attn [B, (T,) K, N]
            (N = G * G tokens)

Inputs of any size are resized to the model's image size. Initial slots are drawn from a
generator seeded with ``seed``, so the same call gives the same entities.

:meth:`Perception.encode` runs its :class:`Encoder`: the model's inference arithmetic
(:meth:`.core.slot_filter.SlotFilter.inference_path`), eager or through ``torch.compile``. The
node, ``ha eval`` and the held-out metrics of training (:mod:`.training.evaluate`) all encode
through it.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import torch

from ha_msgs_py.entities import Entities, EntitiesError
from ha_msgs_py.envs import ENVS
from ha_msgs_py.errors import HAError

from .checkpoint import CheckpointError, load_model, resolve_weights, weights_fingerprint
from .compiled import Compiled
from .core.slot_filter import SlotFilter
from .device import resolve_device

__all__ = ["Encoder", "Perception", "PerceptionInputError", "default_checkpoint",
           "CHECKPOINT_ROOT"]

CHECKPOINT_ROOT = Path(__file__).resolve().parent / "data" / "checkpoints"


class PerceptionInputError(HAError, ValueError):
    """Images or actions of the wrong shape or type were given to :meth:`Perception.encode`."""


def default_checkpoint(env_name: str) -> Path:
    """The checkpoint directory shipped for ``env_name``:
    ``ha_perception/data/checkpoints/<env>/``, where envs that look alike share one
    (``EnvSpec.checkpoint_env``: an env may name another's)."""
    spec = ENVS.get(str(env_name))
    return CHECKPOINT_ROOT / (spec.checkpoint_env if spec else str(env_name))


class Encoder:
    """A model's inference encode: its inference path (``model.inference_path()``), or with
    ``compile`` the fixed-shape one with both tensor stages through ``torch.compile``
    (:class:`.compiled.Compiled`: once per input shape, eager if the compiler fails). The model
    itself is not changed. UsageError where ``compile`` is asked of a model without such a path.
    """

    def __init__(self, model: SlotFilter, compile: bool = False) -> None:
        self.model = model
        #: the eager inference path (None: the model's one arithmetic, SLATE's)
        self.eager_path = model.inference_path()
        self.path = self.eager_path  #: what a call runs unless asked to run eagerly
        if compile:
            fixed = model.inference_path(fixed_shapes=True)
            self.path = dataclasses.replace(
                fixed, features=Compiled(fixed.features, "the conv encoder"),
                refine=Compiled(fixed.refine, "spatial slot attention"))
        self.compiled = bool(compile)

    def encode(self, images: torch.Tensor, actions: torch.Tensor | None, num_slots: int,
               iterations: int, generator: torch.Generator,
               eager: bool = False) -> dict[str, torch.Tensor]:
        """``model.encode`` of uint8 videos [B, T, H, W, 3] (+ actions [B, T-1, A]) without
        autograd; ``eager``: the eager path even where compiled (an answer that must not wait
        for a compile)."""
        path = self.eager_path if eager else self.path
        with torch.inference_mode():
            return self.model.encode(images, actions, num_slots, iterations, generator, path)


class Perception:
    """A trained dSLATE model behind a numpy interface."""

    def __init__(self, model: SlotFilter, meta: dict | None = None, fingerprint: str = "",
                 device: str = "cpu", compile: bool = False) -> None:
        self.device = resolve_device(device)
        self.model = model.eval().to(self.device)
        #: what :meth:`encode` runs: eager, or compiled with ``compile``
        self.encoder: Encoder = Encoder(self.model, compile)
        self.meta = dict(meta or {})
        #: short SHA-256 of the weights file ("" if not from a file)
        self.fingerprint = fingerprint
        #: the weights file ("" if not from a file)
        self.path = ""

    # the model config's sizes (frozen)
    image_size = property(lambda self: self.model.cfg.image_size, doc="the model's input side S")
    num_slots = property(lambda self: self.model.cfg.slots.num_slots,
                         doc="K when ``num_slots`` is not given (the training K, objects + 1)")
    grid = property(lambda self: self.model.cfg.grid,
                    doc="token grid side G; attn has N = G * G entries per slot")
    z_dim = property(lambda self: self.model.cfg.slots.z_dim + self._extra,
                     doc="Dz, the width of z (the slot vector's and any identity features')")

    @property
    def _extra(self) -> int:
        """Width of the identity features the model appends to z (``identity_extra``)."""
        return int(getattr(self.model, "identity_extra", 0))

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, device: str = "auto",
                        compile: bool = False) -> "Perception":
        """Load a checkpoint directory (or weights file) onto ``device`` (auto | cpu | cuda |
        cuda:N). ``compile``: encode through ``torch.compile`` (:class:`Encoder`; seconds to tens
        of seconds per new batch size or K on first use, then faster than eager:
        ``benchmarks/results/encode-*.md``); the probe runs eagerly.

        Raises CheckpointError (a ValueError) for a bad checkpoint (missing, corrupt, not its
        config's, non-finite weights, or a :meth:`probe` frame that encodes to non-finite slot
        states), UsageError for a device this machine does not have.
        """
        dev = resolve_device(device)  # before loading: a bad device fails fast
        model, meta = load_model(path)
        weights = resolve_weights(path)
        for name, tensor in model.state_dict().items():
            if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
                raise CheckpointError(f"checkpoint {weights} holds non-finite weights ({name}); "
                                      f"nothing loaded")
        perception = cls(model, meta, weights_fingerprint(path), str(dev), compile=compile)
        perception.path = str(weights)
        perception.probe()
        return perception

    def probe(self, num_slots: int | None = None) -> None:
        """Encode a grey probe frame; a CheckpointError naming the weights file when its slot
        states are not finite (the node and ``ha perceive`` refuse such a model before using it).
        A compiled model probes eagerly: the answer does not wait for a compile.
        """
        grey = np.full((1, self.image_size, self.image_size, 3), 128, np.uint8)
        try:
            self.encode(grey, num_slots=num_slots, eager=True)
        except EntitiesError as exc:
            raise CheckpointError(f"checkpoint {self.path or '(in memory)'}: a probe frame gives "
                                  f"broken slot states ({exc}); nothing loaded") from None

    def encode(self, images: np.ndarray, actions: np.ndarray | None = None,
               num_slots: int | None = None,
               iterations: int | None = None, seed: int = 0, *,
               eager: bool = False) -> Entities:
        """Entities of images [B, H, W, 3] or of videos [B, T, H, W, 3] filtered with actions [B,
        T-1, 6].

        ``iterations`` defaults to the checkpoint's ``infer_iterations`` (the buffer setting, 7,
        App. B.2); ``num_slots`` to the training K. ``eager``: run the eager path of a compiled
        Perception (an answer that must not wait for a compile).
        """
        x, a, video = self._check(images, actions)
        k = self.num_slots if num_slots is None else int(num_slots)
        if k < 1:
            raise PerceptionInputError(f"num_slots must be >= 1, got {k}")
        it = self.model.cfg.infer_iterations if iterations is None else int(iterations)
        if it < 1:
            raise PerceptionInputError(f"iterations must be >= 1, got {it}")
        gen = torch.Generator().manual_seed(int(seed))
        out = self.encoder.encode(x, a, k, it, gen, eager=eager)
        slots, attn = out["slots"], out["attn"]
        dz = self.model.cfg.slots.z_dim
        z, s = slots[..., :dz], slots[..., dz:]
        if self._extra:  # identity features beside the learned z (spatial.align_*)
            z = torch.cat([z, self.model.identity_features(x, attn).to(z)], -1)
        z, s, attn = z.cpu().numpy(), s.cpu().numpy(), attn.cpu().numpy()
        if not video:
            z, s, attn = z[:, 0], s[:, 0], attn[:, 0]
        return Entities(z, s, attn)

    def _check(self, images, actions) -> tuple[torch.Tensor, torch.Tensor | None, bool]:
        arr = np.asarray(images)
        if arr.dtype != np.uint8:
            raise PerceptionInputError(f"images must be uint8, got {arr.dtype}")
        if arr.ndim not in (4, 5) or arr.shape[-1] != 3:
            raise PerceptionInputError(f"images must be [B, H, W, 3] or [B, T, H, W, 3], got "
                                       f"{arr.shape}")
        video = arr.ndim == 5
        if not video:
            if actions is not None:
                raise PerceptionInputError("actions need videos [B, T, H, W, 3]")
            return torch.from_numpy(np.ascontiguousarray(arr[:, None])), None, False
        b, t = arr.shape[:2]
        if t == 1 and actions is None:
            return torch.from_numpy(np.ascontiguousarray(arr)), None, True
        act = None if actions is None else np.asarray(actions, dtype=np.float32)
        if act is None or act.shape != (b, t - 1, self.model.cfg.dynamics.action_dim):
            raise PerceptionInputError(f"videos of {t} frames need actions [{b}, {t - 1}, "
                                       f"{self.model.cfg.dynamics.action_dim}], got "
                                       f"{None if act is None else act.shape}")
        if not np.all(np.isfinite(act)):
            raise PerceptionInputError("actions hold non-finite values")
        return torch.from_numpy(np.ascontiguousarray(arr)), torch.from_numpy(act), True
