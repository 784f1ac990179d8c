"""The inference paths of spatial slot attention's refinement (``infer``, ``fixed``:
``spatial.infer``) against the training loop: the same entities on every shipped checkpoint, and
the eps term of the relative values exact where it matters (empty slots)."""
import dataclasses

import numpy as np
import pytest
import torch

from ha_msgs_py.errors import UsageError
from ha_perception.api import Perception, default_checkpoint
from ha_perception.config import named_config
from ha_perception.model import build_model
from ha_perception.spatial.attention import FIXED, INFER
from ha_perception.spatial.infer import _relative_mean, _tokens
from ha_perception.spatial.seeds import EMPTY_POSITION, EMPTY_SIGMA
from ha_sim_bridge.envs import make_env

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _plain(sa, inputs, fg, u, p, sigma, iterations):
    """The refinement's training loop, without autograd."""
    with torch.no_grad():
        return sa.refine(inputs, fg, u, p, sigma, iterations)


@pytest.mark.parametrize("env", ["block-rearrange", "block-stack", "tabletop-rearrange"])
@pytest.mark.parametrize("objects, slots", [(4, 5), (7, 8), (3, 8)])
def test_the_inference_path_gives_the_training_loops_entities(env, objects, slots):
    """Current + goal frames of a task, encoded by Perception.encode (the inference path) and by
    the training loop (in eval mode, as control runs it): entities and masks within 1e-3, the
    float rounding of the checkpoint's iterations (3 objects in 8 slots: empty slots)."""
    perception = Perception.from_checkpoint(default_checkpoint(env), device="cpu")
    e = make_env(env, num_objects=objects)
    obs, _ = e.reset(seed=3)
    e.close()
    pair = np.stack([obs["image"], obs["goal"]])
    fast = perception.encode(pair, num_slots=slots)
    with torch.no_grad():
        out = perception.model.encode(torch.from_numpy(pair[:, None]), None, slots,
                                      perception.model.cfg.infer_iterations)
    plain = out["slots"][:, 0].numpy()
    dz = perception.model.cfg.slots.z_dim  # the slot vector; identity features follow it in z
    np.testing.assert_allclose(fast.z[..., :dz], plain[..., :dz], atol=1e-3)
    np.testing.assert_allclose(fast.s, plain[..., dz:], atol=1e-3)
    np.testing.assert_allclose(fast.attn, out["attn"][:, 0].numpy(), atol=1e-3)


def _slot_attention(rel_hidden: int = 8):
    cfg, _ = named_config("cpu")
    model = build_model(cfg)
    sa = model.slot_attention
    if sa.rel is None or sa.rel[0].out_features != rel_hidden:
        sa.rel = torch.nn.Sequential(torch.nn.Linear(2, rel_hidden), torch.nn.ReLU(),
                                     torch.nn.Linear(rel_hidden, sa.core.width))
    return sa.eval()


def _random_states(sa, graded: float):
    """Two images' inputs, foreground (one blob each, the second of share ``graded``) and 4
    random slots: (inputs, fg, u, p, sigma)."""
    grid = sa.grid
    b, k, n = 2, 4, grid * grid
    fg = torch.zeros(b, n)
    fg[0, 3 * grid + 2:3 * grid + 6] = 1.0
    fg[1, 10 * grid + 10:10 * grid + 13] = graded
    inputs = torch.randn(b, n, sa.core.to_k.in_features)
    u = torch.randn(b, k, sa.core.width)
    p = torch.rand(b, k, 2)
    return inputs, fg, u, p, torch.full((b, k, 2), 0.1)


def test_random_states_and_an_empty_slot_match_the_plain_loop():
    torch.manual_seed(0)
    sa = _slot_attention()
    inputs, fg, u, p, sigma = _random_states(sa, 0.5)
    p[0, 1], sigma[0, 1] = EMPTY_POSITION, EMPTY_SIGMA  # an empty slot
    want = _plain(sa, inputs, fg, u, p, sigma, 3)
    got = sa.refine(inputs, fg, u, p, sigma, 3, path=INFER)
    for g, w in zip(got[:3], want[:3]):
        torch.testing.assert_close(g, w, atol=1e-5, rtol=1e-5)
    # the logits of random slots amplify the two paths' rounding (sums in another order): about
    # 1e-6 of attention after one iteration, a few 1e-5 after three
    torch.testing.assert_close(got[3], want[3], atol=1e-4, rtol=1e-4)


def test_an_unknown_path_is_refused_by_name():
    sa = _slot_attention()
    inputs, fg, u, p, sigma = _random_states(sa, 0.5)
    with pytest.raises(UsageError, match=r"unknown refinement path 'fast'; choose one of train, "
                                         r"infer, fixed"):
        sa.refine(inputs, fg, u, p, sigma, 3, path="fast")


def test_the_fixed_path_reads_every_token_with_the_same_result(monkeypatch):
    """torch.compile needs fixed shapes, so the fixed path (what the compiled encoder compiles)
    reads the relative values of every token instead of the foreground subset: the same slots."""
    import ha_perception.spatial.infer as spatial_infer

    torch.manual_seed(2)
    sa = _slot_attention()
    inputs, fg, u, p, sigma = _random_states(sa, 0.75)
    n = fg.shape[1]
    seen = []
    real = spatial_infer._relative_mean

    def spy(sa_, w, p_, sigma_, tokens, background=None):
        seen.append(tokens)
        return real(sa_, w, p_, sigma_, tokens, background)

    monkeypatch.setattr(spatial_infer, "_relative_mean", spy)
    subset = sa.refine(inputs, fg, u, p, sigma, 3, path=INFER)
    assert seen[-1] is not None and len(seen[-1]) < n  # infer: the foreground subset
    every = sa.refine(inputs, fg, u, p, sigma, 3, path=FIXED)
    assert seen[-1] is None  # fixed: every token
    for g, w in zip(every, subset):
        torch.testing.assert_close(g, w, atol=1e-5, rtol=1e-5)


def test_the_relative_mean_is_exact_for_an_empty_slot_and_without_a_token_left_out():
    torch.manual_seed(1)
    sa = _slot_attention()
    n = sa.grid * sa.grid
    fg = torch.zeros(1, n)
    fg[0, :5] = 1.0
    p = torch.tensor([[[0.1, 0.1], [EMPTY_POSITION, EMPTY_POSITION], [0.5, 0.5]]])
    sigma = torch.tensor([[[0.05, 0.05], [EMPTY_SIGMA, EMPTY_SIGMA], [1.0, 1.0]]])
    w = torch.rand(1, 3, n)
    w[0, 0, 5:] = 1e-9  # eps-sized weights off the foreground
    w[0, 1] = 1.0  # an empty slot reads every token alike
    w = w / w.sum(-1, keepdim=True)
    with torch.inference_mode():
        full = _relative_mean(sa, w, p, sigma, None)
        part = _relative_mean(sa, w, p, sigma, _tokens(fg))
        assert _tokens(torch.ones(1, n)) is None
    torch.testing.assert_close(part[0, 1], full[0, 1], atol=1e-5, rtol=1e-4)  # exact
    torch.testing.assert_close(part, full, atol=1e-5, rtol=1e-5)
    assert _tokens(fg).tolist() == [0, 1, 2, 3, 4, 5]  # the foreground, then one token outside


@pytest.mark.parametrize("share", [0.0, 0.25])
def test_infer_appearance_scales_q_k_outside_training_in_both_loops(share, monkeypatch):
    """cfg.infer_appearance scales the appearance term in eval mode only: the inference path and
    the training loop agree on it, share 0 never computes q, and training keeps the learned
    weight."""
    torch.manual_seed(2)
    sa = _slot_attention()
    grid, n = sa.grid, sa.grid * sa.grid
    b, k = 2, 4
    fg = torch.zeros(b, n)
    fg[:, 2 * grid + 2:2 * grid + 8] = 1.0
    fg[:, 9 * grid + 4:9 * grid + 7] = 1.0
    inputs = torch.randn(b, n, sa.core.to_k.in_features)
    u = torch.randn(b, k, sa.core.width)
    p = torch.rand(b, k, 2)
    sigma = torch.full((b, k, 2), 0.08)
    full = _plain(sa, inputs, fg, u, p, sigma, 3)
    sa.cfg = dataclasses.replace(sa.cfg, infer_appearance=share)
    assert float(sa.appearance) == pytest.approx(share * float(sa.log_appearance.exp()))
    want = _plain(sa, inputs, fg, u, p, sigma, 3)
    if share == 0.0:
        calls = []
        monkeypatch.setattr(sa.core.to_q, "forward", lambda x: calls.append(x) or x)
    got = sa.refine(inputs, fg, u, p, sigma, 3, path=INFER)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, atol=1e-5, rtol=1e-5)
    if share == 0.0:
        assert calls == []
        monkeypatch.undo()
    assert not torch.allclose(want[3], full[3], atol=1e-4)  # the share changed the attention
    sa.train()
    assert float(sa.appearance) == pytest.approx(float(sa.log_appearance.exp()))
    trained = _plain(sa, inputs, fg, u, p, sigma, 3)
    torch.testing.assert_close(trained[3], full[3])
