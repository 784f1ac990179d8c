"""dSLATE modules on tiny sizes: shapes, slot equivariance, the z copy, learning a small batch."""
import dataclasses

import pytest
import torch

from ha_perception.config import SlateConfig, SpatialSlotsConfig, named_config
from ha_perception.core.dynamics import Dynamics
from ha_perception.core.slot_attention import SlotAttention
from ha_perception.core.slot_filter import LossWeights
from ha_perception.model import build_model
from ha_perception.slate.dvae import DVAEConfig, cosine_anneal
from ha_perception.slate.model import Slate
from ha_perception.spatial.model import SpatialSlots

from tiny_models import DYN, SLOTS, tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_the_config_picks_the_model():
    """One factory: the paper preset builds SLATE, the cpu preset spatial slots."""
    assert type(build_model(tiny("slate"))) is Slate
    assert type(build_model(tiny("spatial"))) is SpatialSlots
    assert type(build_model(named_config("paper")[0])) is Slate
    assert type(build_model(named_config("cpu")[0])) is SpatialSlots


def test_presets_follow_table5():
    paper, train = named_config("paper", "block-rearrange")
    assert (paper.image_size, paper.dvae.vocab_size, paper.token_dim) == (64, 4096, 192)
    assert (paper.decoder.layers, paper.decoder.heads, paper.slots.num_slots,
            paper.slots.iterations) == (4, 4, 5, 3)
    assert (paper.slots.z_dim, paper.slots.s_dim) == (96, 96)
    assert (paper.dynamics.layers, paper.dynamics.heads, paper.dynamics.hidden) == (4, 4, 96)
    assert (train["batch_size"], train["lr"], train["warmup_steps"]) == (32, 2e-4, 30000)
    stack, train_stack = named_config("paper", "block-stack")
    assert stack.image_size == 96 and train_stack["lr"] == 3e-4
    cpu, cpu_train = named_config("cpu", "block-rearrange")
    # spatial slots: z is the slot vector, s = (p, 1 - p) the slot's position
    assert isinstance(cpu, SpatialSlotsConfig) and isinstance(paper, SlateConfig)
    assert (cpu.kind, paper.kind, cpu.infer_iterations) == ("spatial", "slate", 7)
    assert (cpu.slots.z_dim, cpu.slots.s_dim) == (64, 4) and cpu_train["identity_weight"] > 0
    sides = {env: (named_config("cpu", env)[0].image_size, named_config("cpu", env)[0].grid)
             for env in ("block-rearrange", "block-stack", "tabletop-rearrange")}
    assert sides == {"block-rearrange": (32, 32), "block-stack": (32, 32),
                     "tabletop-rearrange": (64, 32)}


def test_tau_cosine_anneal():
    cfg = DVAEConfig()
    assert cfg.tau(0) == pytest.approx(1.0)
    assert cfg.tau(15000) == pytest.approx(0.55)
    assert cfg.tau(30000) == cfg.tau(99999) == pytest.approx(0.1)
    assert cosine_anneal(5, 1.0, 0.0, 10) == pytest.approx(0.5)


@pytest.mark.parametrize("kind, tokens, width, terms", [
    ("slate", 16, 16, {"recon", "dvae_mse", "consistency", "pred", "total"}),
    ("spatial", 256, 12, {"recon", "consistency", "track", "total"})])
def test_filter_and_loss_shapes(kind, tokens, width, terms):
    torch.manual_seed(0)
    model = build_model(tiny(kind))
    images = torch.randint(0, 256, (2, 3, 20, 20, 3), dtype=torch.uint8)  # resized to 16
    actions = torch.randn(2, 2, 6)
    obs = model.observe(model.prepare(images).flatten(0, 1))
    assert obs["inputs"].shape == (6, tokens, 16)
    fg = obs["fg"].unflatten(0, (2, 3)) if kind == "spatial" else None
    inputs = obs["inputs"].unflatten(0, (2, 3))
    out = model.filter(inputs, actions, num_slots=4, iterations=3, fg=fg)
    assert out["slots"].shape == (2, 3, 4, width)
    assert out["attn"].shape == (2, 3, 4, tokens)
    assert out["priors"].shape == (2, 2, 4, width)
    torch.testing.assert_close(out["attn"].sum(2), torch.ones(2, 3, tokens))
    losses = model.losses(images, actions, step=0, weights=LossWeights(pred=1.0))
    assert set(losses) == terms
    assert all(torch.isfinite(v) and v.dim() == 0 for v in losses.values())
    warmup = model.losses(images, actions, step=0, independent=True)  # frames from fresh slots
    assert "consistency" not in warmup and torch.isfinite(warmup["total"])
    with pytest.raises(ValueError, match="actions"):
        model.filter(obs["inputs"].unflatten(0, (2, 3)), None)


def test_slot_attention_is_permutation_equivariant():
    torch.manual_seed(0)
    sa = SlotAttention(SLOTS, input_dim=12)
    inputs, slots = torch.randn(2, 10, 12), torch.randn(2, 3, 16)
    perm = torch.tensor([2, 0, 1])
    out, attn = sa(inputs, slots)
    out_p, attn_p = sa(inputs, slots[:, perm])
    torch.testing.assert_close(out_p, out[:, perm], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(attn_p, attn[:, perm], atol=1e-5, rtol=1e-5)
    # also invariant to the order of the inputs' tokens (attn permutes along N)
    tperm = torch.randperm(10)
    out_t, attn_t = sa(inputs[:, tperm], slots)
    torch.testing.assert_close(out_t, out, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(attn_t, attn[:, :, tperm], atol=1e-5, rtol=1e-5)


def test_slot_attention_stays_fp32_under_autocast():
    sa = SlotAttention(SLOTS, input_dim=12)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out, attn = sa(torch.randn(1, 5, 12), torch.randn(1, 3, 16))
    assert out.dtype == attn.dtype == torch.float32


def _trained_dynamics() -> Dynamics:
    torch.manual_seed(0)
    dyn = Dynamics(DYN, z_dim=8, s_dim=8)
    for p in dyn.out.parameters():  # leave the zero init, or the test would be trivial
        torch.nn.init.normal_(p, std=0.5)
    return dyn


def test_dynamics_copies_z_and_is_equivariant():
    dyn = _trained_dynamics()
    h, a = torch.randn(2, 4, 16), torch.randn(2, 6)
    nxt = dyn(h, a)
    assert nxt.shape == h.shape
    assert torch.equal(nxt[..., :8], h[..., :8])  # ẑ_{t+1} = z_t exactly
    assert not torch.allclose(nxt[..., 8:], h[..., 8:])  # the state is predicted
    perm = torch.tensor([3, 1, 0, 2])
    torch.testing.assert_close(dyn(h[:, perm], a), nxt[:, perm], atol=1e-5, rtol=1e-5)


def test_untrained_dynamics_predicts_no_change():
    dyn = Dynamics(DYN, z_dim=8, s_dim=8)
    h = torch.randn(1, 3, 16)
    assert torch.equal(dyn(h, torch.randn(1, 6)), h)


@pytest.mark.parametrize("kind", ["spatial", "slate"])
def test_tiny_model_overfits_one_batch(kind):
    torch.manual_seed(0)
    cfg = tiny(kind)
    if kind == "slate":
        cfg = dataclasses.replace(cfg, dvae=DVAEConfig(vocab_size=8, hidden=8, tau_steps=50))
    model = build_model(cfg)
    images = torch.randint(0, 256, (2, 2, 16, 16, 3), dtype=torch.uint8)
    if kind == "spatial":  # squares on a known background, which the seeds find
        images[:] = 40
        images[:, :, 2:6, 2:6] = torch.tensor([200, 30, 30], dtype=torch.uint8)
        images[:, 1, 9:13, 8:12] = torch.tensor([30, 200, 30], dtype=torch.uint8)
        model.set_background(images[0, :1, ...].clone().fill_(40))
    actions = torch.randn(2, 1, 6)
    opt = torch.optim.Adam(model.param_groups(3e-3, 3e-3))
    first = None
    for step in range(60):
        loss = model.losses(images, actions, step)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first if first is not None else loss.item()
    with torch.no_grad():
        last = model.losses(images, actions, 60)["total"].item()
    assert last < 0.6 * first, (first, last)


def test_identity_loss_trains_z_to_name_the_filters_slots():
    torch.manual_seed(0)
    model = build_model(tiny("slate"))
    images = torch.randint(0, 256, (2, 3, 16, 16, 3), dtype=torch.uint8)
    actions = torch.randn(2, 2, 6)
    identity = LossWeights(identity=1.0)
    losses = model.losses(images, actions, step=0, weights=identity)
    assert torch.isfinite(losses["identity"]) and losses["identity"].dim() == 0
    assert "identity" not in model.losses(images, actions, step=0)  # the paper's losses by default
    warmup = model.losses(images, actions, step=0, weights=identity, independent=True)
    assert "identity" not in warmup
    # the term alone is learnable: z of fresh last-frame slots come to pick out frame 0's slots
    opt = torch.optim.Adam(model.parameters(), 3e-3)
    first = losses["identity"].item()
    for step in range(40):
        loss = model.losses(images, actions, step, weights=identity)["identity"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first, (first, loss.item())
