"""Perception's opt-in compiled encoder: which pieces go through ``torch.compile``, the same
entities, the model left as it was, and the eager fallback when the compiler fails (no real
compile here: it takes tens of seconds; ``benchmarks/bench_encode.py`` times one)."""
import warnings

import numpy as np
import pytest
import torch

import ha_perception.compiled as compiled
from ha_msgs_py.errors import UsageError
from ha_perception.api import Perception, default_checkpoint
from ha_perception.compiled import Compiled
from ha_perception.model import build_model

from tiny_models import tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture
def traced(monkeypatch):
    """torch.compile replaced by a wrapper that records what it was given and called with."""
    seen = {"compiled": [], "calls": []}

    def fake_compile(fn, dynamic=None):
        name = getattr(getattr(fn, "func", fn), "__name__", type(fn).__name__)  # a partial's too
        seen["compiled"].append((name, dynamic))

        def call(*args, **kwargs):
            seen["calls"].append(name)
            return fn(*args, **kwargs)
        return call

    monkeypatch.setattr(compiled.torch, "compile", fake_compile)
    return seen


def test_a_compiled_perception_runs_the_conv_and_the_refinement_compiled(traced):
    eager = Perception.from_checkpoint(default_checkpoint("block-rearrange"), device="cpu")
    fast = Perception.from_checkpoint(default_checkpoint("block-rearrange"), device="cpu",
                                      compile=True)
    # one graph per shape, of the fixed-shape path
    assert traced["compiled"] == [("channels_last", False), ("refine", False)]
    assert fast.encoder.path.refine.eager.keywords == {"path": "fixed"}
    assert eager.encoder.path.refine.keywords == {"path": "infer"}
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (2, 64, 64, 3), dtype=np.uint8)
    traced["calls"].clear()
    got, want = fast.encode(images, num_slots=6), eager.encode(images, num_slots=6)
    assert traced["calls"] == ["channels_last", "refine"]
    np.testing.assert_array_equal(got.z, want.z)
    np.testing.assert_array_equal(got.s, want.s)
    traced["calls"].clear()
    fast.encode(images, num_slots=6, eager=True)  # what a probe runs: no compiled stage
    with torch.no_grad():  # training and no-grad evaluation keep the training arithmetic
        fast.model.encode(torch.from_numpy(images[:, None]), None, 6, 7)
    assert traced["calls"] == []


def test_the_encoder_leaves_the_model_as_it_was(traced):
    """The compiled stages belong to the Perception's encoder: the model has no attribute patched
    onto it, and a second Perception of the same model encodes eagerly."""
    model = Perception.from_checkpoint(default_checkpoint("block-rearrange"), device="cpu").model
    state = lambda: {name: {k: id(v) for k, v in vars(m).items()}  # noqa: E731
                     for name, m in model.named_modules()}
    before = state()
    fast = Perception(model, compile=True)
    assert state() == before
    traced["calls"].clear()
    Perception(model).encode(np.zeros((1, 64, 64, 3), np.uint8))
    assert traced["calls"] == [] and fast.encoder.compiled


def test_a_model_without_a_compiled_path_is_refused_by_name():
    with pytest.raises(UsageError, match="Slate has no compiled inference path"):
        Perception(build_model(tiny("slate")), compile=True)


def test_a_failed_compile_warns_once_and_runs_eagerly(monkeypatch):
    def broken_compile(fn, dynamic=None):
        def call(*args, **kwargs):
            raise RuntimeError("no C++ compiler\nmore")
        return call

    monkeypatch.setattr(compiled.torch, "compile", broken_compile)
    fn = Compiled(lambda x: x + 1, "the test function")
    with pytest.warns(RuntimeWarning, match="torch.compile of the test function failed "
                                            r"\(RuntimeError: no C\+\+ compiler\)"):
        assert fn(1) == 2
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert fn(2) == 3 and fn.failure == "RuntimeError: no C++ compiler"
