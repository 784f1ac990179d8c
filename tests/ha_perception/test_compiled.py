"""Perception's opt-in compiled encode: which pieces go through ``torch.compile``, the same
entities, and the eager fallback when the compiler fails (no real compile here: it takes tens of
seconds; ``benchmarks/bench_entities.py --compile`` times one)."""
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
        seen["compiled"].append((getattr(fn, "__name__", type(fn).__name__), dynamic))

        def call(*args, **kwargs):
            seen["calls"].append(getattr(fn, "__name__", type(fn).__name__))
            return fn(*args, **kwargs)
        return call

    monkeypatch.setattr(compiled.torch, "compile", fake_compile)
    return seen


def test_a_compiled_perception_runs_the_conv_and_the_refinement_compiled(traced):
    eager = Perception.from_checkpoint(default_checkpoint("block-rearrange"), device="cpu")
    fast = Perception.from_checkpoint(default_checkpoint("block-rearrange"), device="cpu",
                                      compile=True)
    # one graph per shape
    assert traced["compiled"] == [("Sequential", False), ("infer_compiled", False)]
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (2, 64, 64, 3), dtype=np.uint8)
    traced["calls"].clear()
    got, want = fast.encode(images, num_slots=6), eager.encode(images, num_slots=6)
    assert traced["calls"] == ["Sequential", "infer_compiled"]
    np.testing.assert_array_equal(got.z, want.z)
    np.testing.assert_array_equal(got.s, want.s)
    with torch.no_grad():  # training and no-grad evaluation stay eager
        traced["calls"].clear()
        fast.model.encode(torch.from_numpy(images[:, None]), None, 6, 7)
        assert traced["calls"] == []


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


def test_eager_runs_this_threads_compiled_functions_eagerly_only(traced):
    import threading

    def double(x):
        return 2 * x

    fn = Compiled(double, "doubling")
    with compiled.eager():
        assert fn(3) == 6 and traced["calls"] == []  # the eager function itself
        other = threading.Thread(target=fn, args=(4,))
        other.start()
        other.join()
        assert traced["calls"] == ["double"]  # another thread keeps the compiled one
    assert fn(5) == 10 and traced["calls"] == ["double", "double"]
