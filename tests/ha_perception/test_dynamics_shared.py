"""The dynamics' shared-state path (a planner scoring many actions from one state) is the same
function as the plain batched path, and is taken only for a broadcast state in eval mode."""
from __future__ import annotations

import pytest
import torch

from ha_perception.core.dynamics import Dynamics, DynamicsConfig


def _model(layers: int, heads: int = 4, hidden: int = 32, s_dim: int = 4) -> Dynamics:
    torch.manual_seed(layers)
    d = Dynamics(DynamicsConfig(layers=layers, heads=heads, hidden=hidden), z_dim=8, s_dim=s_dim)
    for p in d.parameters():  # the output layer starts at zero: give every weight a value
        torch.nn.init.normal_(p, std=0.3)
    d.set_action_stats(torch.linspace(-0.1, 0.1, 6), torch.linspace(0.05, 0.2, 6))
    return d.eval()


@pytest.mark.parametrize("layers,slots", [(1, 1), (1, 5), (2, 8), (3, 4)])
def test_broadcast_state_gives_the_plain_batched_result(layers, slots):
    d = _model(layers)
    s = torch.randn(slots, 4)
    a = torch.randn(37, 6)
    with torch.no_grad():
        shared = d.predict_state(s.expand(37, slots, 4), a)
        plain = d.predict_state(s.expand(37, slots, 4).contiguous(), a)
        one_by_one = torch.stack([d.predict_state(s[None], a[i:i + 1])[0] for i in range(37)])
    assert shared.shape == (37, slots, 4)
    assert float((plain - s).abs().max()) > 0.1  # the model moves the entities: a real comparison
    torch.testing.assert_close(shared, plain, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(shared, one_by_one, atol=1e-5, rtol=1e-5)
    # candidates with different actions get different predictions
    assert float((shared[0] - shared[1]).abs().max()) > 1e-3


def test_shared_path_is_only_for_eval_and_a_real_broadcast(monkeypatch):
    d = _model(2)
    calls = []
    original = Dynamics._predict_shared
    monkeypatch.setattr(Dynamics, "_predict_shared",
                        lambda self, s, a: calls.append(s.shape) or original(self, s, a))
    s, a = torch.randn(3, 4), torch.randn(5, 6)
    with torch.no_grad():
        d.predict_state(s.expand(5, 3, 4), a)
        assert calls == [(3, 4)]
        d.predict_state(s.expand(5, 3, 4).contiguous(), a)  # equal rows, but not a broadcast
        d.predict_state(s.expand(1, 3, 4), a[:1])  # a batch of one has nothing to share
        d.train()
        d.predict_state(s.expand(5, 3, 4), a)  # training keeps the plain path (dropout, autograd)
    assert calls == [(3, 4)]


def test_shared_path_is_differentiable_like_the_plain_path():
    d = _model(2)
    s = torch.randn(4, 4)
    grads = []
    for broadcast in (True, False):
        a = torch.randn(6, 6, generator=torch.Generator().manual_seed(0)).requires_grad_(True)
        states = s.expand(6, 4, 4) if broadcast else s.expand(6, 4, 4).contiguous()
        (d.predict_state(states, a) ** 2).sum().backward()  # eval mode, grad enabled
        grads.append(a.grad)
    assert float(grads[0].abs().sum()) > 0
    torch.testing.assert_close(grads[0], grads[1], atol=1e-5, rtol=1e-4)


def test_mismatched_batches_fail_as_on_the_plain_path():
    d = _model(1)
    s = torch.randn(3, 4)
    with torch.no_grad(), pytest.raises(RuntimeError):
        d.predict_state(s.expand(3, 3, 4), torch.randn(5, 6))
    no_blocks = _model(0)
    with torch.no_grad():
        out = no_blocks.predict_state(s.expand(5, 3, 4), torch.randn(5, 6))
    assert out.shape == (5, 3, 4)
