"""Spatial slots (the cpu filter's object prior): background, seeds, slot pairing and their loss
terms.

Expected values are computed by hand on made-up tensors; the dataset test scores the median
background against what the segmentation says the background pixels show.
"""
import dataclasses

import numpy as np
import pytest
import torch

from ha_perception.config import named_config
from ha_perception.core.slot_attention import SlotAttentionConfig
from ha_perception.core.slot_filter import LossWeights
from ha_perception.model import build_model
from ha_perception.spatial.attention import grid_coords, position_to_state, state_to_position
from ha_perception.spatial.objectives import identity_nce, pair_slots, track_loss
from ha_perception.spatial.seeds import (
    EMPTY_POSITION,
    EMPTY_SIGMA,
    estimate_background,
    seed_slots,
    snap_to_seeds,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: slot attention of slot vectors of width 8 (the state s outside them), 3 iterations
SLOTS = SlotAttentionConfig(num_slots=3, iterations=3, slot_dim=12, z_dim=8, mlp_hidden=16)


@pytest.fixture(autouse=True)
def _own_rng():
    """Tests here may seed torch's global generator; later tests get it back as it was."""
    with torch.random.fork_rng():
        yield


def squares(grid: int, boxes: list[tuple[int, int, int, int]]) -> torch.Tensor:
    """A [1, G*G] foreground map with the given (row0, row1, col0, col1) boxes set to 1."""
    fg = torch.zeros(grid, grid)
    for r0, r1, c0, c1 in boxes:
        fg[r0:r1, c0:c1] = 1.0
    return fg.reshape(1, -1)


def centre(grid: int, r0: int, r1: int, c0: int, c1: int) -> tuple[float, float]:
    """(x, y) of a box's centre in [0, 1] token-centre coordinates."""
    return ((c0 + c1) / 2 / grid, (r0 + r1) / 2 / grid)


def test_state_is_position_and_its_complement():
    p = torch.tensor([[0.2, 0.9]])
    s = position_to_state(p)
    assert s[0].tolist() == pytest.approx([0.2, 0.9, 0.8, 0.1])
    assert state_to_position(s)[0].tolist() == pytest.approx(p[0].tolist())
    # clamped
    assert state_to_position(torch.tensor([[1.5, -0.2, -0.5, 1.2]])).tolist() == [[1.0, 0.0]]


def test_seeds_one_per_separate_blob_at_its_centre():
    g = 16
    boxes = [(1, 4, 1, 4), (10, 14, 2, 5), (5, 8, 11, 15)]
    p, sigma = seed_slots(squares(g, boxes), grid_coords(g), 3, 8, 0.5 / g, 0.25)
    got = sorted(map(tuple, p[0].tolist()))
    want = sorted(centre(g, *b) for b in boxes)
    assert np.allclose(got, want, atol=1e-6)
    # the spread of a w-token-wide box of token centres is the std of w evenly spaced points
    w = 3
    assert sigma[0].min().item() == pytest.approx(np.std(np.arange(w)) / g, rel=1e-4)


def test_seeds_cut_a_stack_of_three_across():
    g = 24
    stack = [(4, 8, 10, 14), (8, 12, 10, 14), (12, 16, 10, 14)]  # three touching blocks, one blob
    single = (18, 22, 2, 6)
    p, _ = seed_slots(squares(g, stack + [single]), grid_coords(g), 4, 8, 0.5 / g, 0.25)
    got = sorted(map(tuple, p[0].tolist()), key=lambda q: (q[0], q[1]))
    want = sorted([centre(g, *b) for b in stack + [single]], key=lambda q: (q[0], q[1]))
    assert np.allclose(got, want, atol=0.5 / g)


def test_seeds_of_graded_blobs_are_their_weighted_mean_and_spread():
    """A blob's seed is the fg-weighted mean and standard deviation of its token centres (fg in
    (1/2, 1], as on tabletop's 2 x 2 tokens)."""
    g = 16
    fg = squares(g, [(2, 6, 3, 6), (9, 15, 9, 12)])
    fg[0, 2 * g + 3], fg[0, 5 * g + 5] = 0.75, 0.625  # graded tokens of the first blob
    p, sigma = seed_slots(fg, grid_coords(g), 2, 8, 0.0001, 0.25)
    xy = grid_coords(g).double().numpy()
    w = fg[0].double().numpy() * (np.arange(g * g) // g < 7)  # the first blob's tokens
    mean = (w[:, None] * xy).sum(0) / w.sum()
    std = np.sqrt((w[:, None] * (xy - mean) ** 2).sum(0) / w.sum())
    first = int(np.argmin(p[0, :, 1]))
    assert p[0, first].tolist() == pytest.approx(mean.tolist(), abs=1e-6)
    assert sigma[0, first].tolist() == pytest.approx(std.tolist(), abs=1e-6)
    # a stack's seeds are a fixed point of Lloyd's steps: each is the mean of the tokens nearest
    # to it (k-means stops once its assignment repeats), and more steps change nothing
    stack = squares(g, [(1, 15, 6, 10)])  # one tall blob, cut into three
    few = seed_slots(stack, grid_coords(g), 3, 8, 0.5 / g, 0.25)
    nearest = torch.cdist(grid_coords(g), few[0][0]).argmin(1)
    inside = stack[0] > 0
    for j in range(3):
        mine = inside & (nearest == j)
        assert few[0][0, j].tolist() == pytest.approx(grid_coords(g)[mine].mean(0).tolist(),
                                                      abs=1e-6)
    many = seed_slots(stack, grid_coords(g), 3, 60, 0.5 / g, 0.25)
    assert torch.equal(few[0], many[0]) and torch.equal(few[1], many[1])


def test_seeds_split_a_blob_only_while_each_part_can_hold_an_object():
    from ha_perception.spatial.seeds import EMPTY_POSITION, EMPTY_SIGMA

    g = 16
    two = squares(g, [(2, 5, 2, 5), (9, 12, 9, 12)])  # two 9-token objects
    # 3 seeds, objects of 9 tokens: splitting a 9-token blob would leave 4.5 per seed (< 0.6 x 9)
    p, sigma = seed_slots(two, grid_coords(g), 3, 4, 0.5 / g, 0.25, min_mass=0.6 * 9)
    assert (sorted(map(tuple, p[0, :2].tolist()))
            == sorted([centre(g, 2, 5, 2, 5), centre(g, 9, 12, 9, 12)]))
    assert (p[0, 2].tolist() == [EMPTY_POSITION] * 2
            and sigma[0, 2].tolist() == pytest.approx([EMPTY_SIGMA] * 2))
    # without an object size (0), the heaviest blob takes the spare seed
    p, _ = seed_slots(two, grid_coords(g), 3, 4, 0.5 / g, 0.25)
    assert torch.all(p[0] >= 0)
    one = squares(g, [(7, 8, 7, 8)])  # a single token: it can never take a second seed
    p, _ = seed_slots(one, grid_coords(g), 4, 4, 0.5 / g, 0.25)
    assert (p[0, :, 0] >= 0).sum().item() == 1
    p, sigma = seed_slots(torch.zeros(1, g * g), grid_coords(g), 2, 4, 0.5 / g, 0.25)
    assert p[0].tolist() == [[EMPTY_POSITION] * 2] * 2  # an empty image: every slot empty


def test_an_empty_slot_attends_to_nothing():
    model = build_model(tiny_spatial()).eval()
    images = torch.zeros(1, 1, 16, 16, 3, dtype=torch.uint8)
    # one object, two object slots
    images[:, :, 2:6, 2:6] = torch.tensor([200, 30, 30], dtype=torch.uint8)
    model.set_background(torch.zeros(4, 16, 16, 3, dtype=torch.uint8))
    with torch.no_grad():
        attn = model.encode(images, None, 3, 3)["attn"][0, 0]  # slots: object, empty, background
    masses = attn.sum(-1).tolist()
    assert sum(m < 1e-3 for m in masses[:2]) == 1 and masses[-1] > 100


def test_background_estimate_recovers_the_empty_scene(tmp_path):
    from ha_perception.training.videos import EVAL_KEYS, load_videos
    from ha_sim_bridge.dataset import generate

    generate("block-rearrange", tmp_path / "d", episodes=12, num_objects=4, shard_size=12, seed=3,
             progress=False)
    v = load_videos(tmp_path / "d", EVAL_KEYS)
    frames = v.arrays["images"].reshape(-1, *v.arrays["images"].shape[2:])
    seg = v.arrays["segmentation"].reshape(-1, *v.arrays["segmentation"].shape[2:])
    bg = estimate_background(torch.from_numpy(frames).permute(0, 3, 1, 2).float()).permute(
        1, 2, 0).numpy()
    # what each pixel shows in the frames where no object covers it (ground truth, for scoring
    # only)
    free = seg < 0
    seen = (frames * free[..., None]).sum(0) / np.maximum(free.sum(0), 1)[..., None]
    covered_always = free.sum(0) == 0
    assert covered_always.mean() < 0.01
    err = np.abs(bg - seen)[~covered_always]
    assert err.max() <= 1.0, "the median is exactly the background wherever objects come and go"


def test_pair_slots_leaves_the_moved_pair():
    # 3 object slots over 6 tokens: slots 0 and 2 stay, slot 1 moves from token 2 to token 5;
    # the next frame lists its slots in another order
    at = torch.tensor([[[1, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0], [0, 0, 0, 1, 0, 0]]],
                      dtype=torch.float32)
    nxt = torch.tensor([[[0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 0, 1], [1, 0, 0, 0, 0, 0]]],
                       dtype=torch.float32)
    match, valid = pair_slots(at, nxt)
    assert match.tolist() == [[2, 1, 0]] and valid.all()


def test_empty_slots_are_paired_last_and_left_out_of_the_terms():
    # slot 2 empty
    at = torch.tensor([[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0]]], dtype=torch.float32)
    # slot 0 empty
    nxt = torch.tensor([[[0, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0]]], dtype=torch.float32)
    match, valid = pair_slots(at, nxt, torch.tensor([[True, True, False]]),
                              torch.tensor([[False, True, True]]))
    assert match.tolist() == [[2, 1, 0]] and valid.tolist() == [[True, True, False]]
    s = position_to_state(torch.tensor([[[0.2, 0.2], [0.5, 0.5], [0.9, 0.9]]]))
    prior = s[:, [2, 1, 0]].clone()
    assert track_loss(prior, s, match, valid).item() == pytest.approx(0.0, abs=1e-7)
    prior[0, 2] = 5.0  # whatever the empty slot predicts costs nothing
    assert track_loss(prior, s, match, valid).item() == pytest.approx(0.0, abs=1e-7)
    assert track_loss(prior, s, match).item() > 10  # unmasked, it would
    z = torch.eye(3)[None] * 4.0
    low = identity_nce(z, z[:, [2, 1, 0]], match, 1.0, valid, torch.tensor([[False, True, True]]))
    assert low.item() < 1e-5  # the empty candidate is no competitor, the empty row no term


def test_track_loss_low_on_the_right_pairing_high_on_a_wrong_one():
    nxt = position_to_state(torch.tensor([[[0.1, 0.1], [0.9, 0.8], [0.5, 0.2]]]))
    match = torch.tensor([[2, 1, 0]])
    right = nxt[:, [2, 1, 0]]
    assert track_loss(right, nxt, match).item() == pytest.approx(0.0, abs=1e-7)
    wrong = nxt[:, [0, 1, 2]]  # slot 0 predicted where slot 2's object is and vice versa
    d = ((nxt[0, 0] - nxt[0, 2]) ** 2).sum().item()
    assert track_loss(wrong, nxt, match).item() == pytest.approx(2 * d / 3, rel=1e-5)


def test_identity_nce_low_when_z_names_its_pair_high_when_shuffled():
    z = torch.eye(3)[None] * 4.0  # three well separated identities
    match = torch.tensor([[1, 2, 0]])
    z_next = z[:, [2, 0, 1]]  # next-frame slot match[k] holds identity k
    low = identity_nce(z, z_next, match, 1.0).item()
    high = identity_nce(z, z, match, 1.0).item()
    assert low < 1e-5 and high > 10.0
    # by hand: logits -d^2 with d^2 = 32 off the diagonal
    assert high == pytest.approx(-np.log(np.exp(-32) / (1 + 2 * np.exp(-32))), rel=1e-4)


def tiny_spatial(object_mass: float = 16.0):
    cfg, _ = named_config("cpu", "block-rearrange")
    return dataclasses.replace(cfg, image_size=16, conv_hidden=8, token_dim=16,
                               spatial=dataclasses.replace(cfg.spatial, object_mass=object_mass),
                               slots=dataclasses.replace(cfg.slots, num_slots=3, slot_dim=12,
                                                         z_dim=8, mlp_hidden=16, iterations=2),
                               decoder=dataclasses.replace(cfg.decoder, hidden=8, layers=1),
                               dynamics=dataclasses.replace(
                                   cfg.dynamics, layers=1, heads=2, hidden=16))


def test_object_mass_is_measured_on_the_training_frames(tmp_path):
    from ha_perception.training.trainer import with_object_mass
    from ha_perception.training.videos import VideoSet

    frames = np.zeros((3, 2, 16, 16, 3), np.uint8)
    for i in range(6):  # two 16-pixel objects per frame, never twice at the same place
        e, t = divmod(i, 2)
        frames[e, t, 2 * i:2 * i + 4, 0:4] = 200
        frames[e, t, 2 * i:2 * i + 4, 10:14] = 100
    videos = VideoSet({"images": frames}, 2, "made up")
    cfg = with_object_mass(tiny_spatial(object_mass=0.0), videos, 0)
    assert cfg.spatial.object_mass == pytest.approx(16.0)


def test_spatial_model_losses_and_the_entity_layout():
    torch.manual_seed(0)
    model = build_model(tiny_spatial())
    images = torch.zeros(2, 3, 16, 16, 3, dtype=torch.uint8)
    images[:, :, 2:6, 2:6] = torch.tensor([200, 30, 30], dtype=torch.uint8)
    images[:, :, 9:13, 8:12] = torch.tensor([30, 200, 30], dtype=torch.uint8)
    model.set_background(torch.zeros(4, 16, 16, 3, dtype=torch.uint8))
    losses = model.losses(images, torch.zeros(2, 2, 6), step=0, weights=LossWeights(identity=1.0))
    assert {"recon", "consistency", "track", "identity", "total"} <= set(losses)
    assert all(torch.isfinite(v) for v in losses.values())
    losses["total"].backward()
    out = model.eval().encode(images[:, :1], None, 3, 3)
    s = out["slots"][0, 0, :, 8:]
    # s = (p, 1 - p); the two object slots sit on the two squares (token centres in [0, 1])
    assert torch.allclose(s[:, :2] + s[:, 2:], torch.ones(3, 2))
    got = sorted(map(tuple, s[:2, :2].tolist()))
    assert np.allclose(got, sorted([(4 / 16, 4 / 16), (10 / 16, 11 / 16)]), atol=0.07)
    assert out["attn"].shape == (2, 1, 3, 256)


def test_snap_to_seeds_moves_each_movable_slot_onto_its_own_seed():
    p = torch.tensor([[[0.1, 0.1], [0.12, 0.1], [0.9, 0.9], [0.5, 0.5]]])
    sigma = torch.full((1, 4, 2), 0.05)
    movable = torch.tensor([[True, True, True, False]])
    seeds = torch.tensor([[[0.8, 0.85], [0.2, 0.1], [EMPTY_POSITION, EMPTY_POSITION]]])
    seed_sigma = torch.tensor([[[0.03, 0.03], [0.04, 0.04], [EMPTY_SIGMA, EMPTY_SIGMA]]])
    got, spread = snap_to_seeds(p, sigma, movable, seeds, seed_sigma)
    # slot 2 takes the far seed; of the two near slots the nearer to (0.2, 0.1) takes it and the
    # other keeps its own (two real seeds for three movable slots); the empty seed is skipped
    torch.testing.assert_close(got[0], torch.tensor([[0.1, 0.1], [0.2, 0.1], [0.8, 0.85],
                                                     [0.5, 0.5]]))
    assert spread[0, :, 0].tolist() == pytest.approx([0.05, 0.04, 0.03, 0.05])
    assert p[0, 1].tolist() == pytest.approx([0.12, 0.1])  # the input is left alone


@pytest.mark.parametrize("reseed", [False, True])
def test_infer_reseed_starts_later_frames_at_their_blobs_outside_training(reseed):
    """With spatial.infer_reseed, an eval-mode filter starts frame 1's refinement at frame 1's
    blob seeds (a square that moved, whatever the untrained dynamics predicts); training, and
    the flag off, start it at the prediction."""
    torch.manual_seed(0)
    cfg = tiny_spatial()
    model = build_model(dataclasses.replace(
        cfg, spatial=dataclasses.replace(cfg.spatial, infer_reseed=reseed)))
    model.set_background(torch.zeros(4, 16, 16, 3, dtype=torch.uint8))
    images = torch.zeros(1, 2, 16, 16, 3, dtype=torch.uint8)
    images[:, :, 2:6, 2:6] = torch.tensor([200, 30, 30], dtype=torch.uint8)
    images[:, 0, 9:13, 8:12] = torch.tensor([30, 200, 30], dtype=torch.uint8)
    images[:, 1, 9:13, 1:5] = torch.tensor([30, 200, 30], dtype=torch.uint8)  # moved left
    sa, starts = model.slot_attention, []
    refine = sa.refine

    def spy(inputs, fg, u, p, sigma, iterations=None):
        starts.append((p.clone(), fg.clone()))
        return refine(inputs, fg, u, p, sigma, iterations)

    sa.refine = spy
    for training in (False, True):
        starts.clear()
        model.train(training)
        with torch.no_grad():
            model.encode(images, torch.zeros(1, 1, 6), 3, 2)
        p1, fg1 = starts[1]  # frame 1's refinement
        seeds = sa.initial_state(fg1, 3)[1][0, :2]
        on_seeds = all(torch.isclose(p1[0, j], seeds).all(-1).any() for j in range(2))
        assert on_seeds == (reseed and not training)


def test_slot_relative_values_enter_the_update_as_their_attention_weighted_mean():
    """The step adds sum_n w_kn * rel_mlp((x_n - p_k) / sigma_k) to each slot's update (computed by
    hand)."""
    from ha_perception.spatial.attention import REL_RANGE, SpatialConfig, SpatialSlotAttention

    torch.manual_seed(0)
    sa = SpatialSlotAttention(SLOTS, 6, 4, SpatialConfig(rel_hidden=5)).eval()
    b, k, n = 2, 3, 16
    u, x, fg = torch.randn(b, k, 8), torch.randn(b, n, 6), torch.rand(b, n)
    p, sigma = torch.rand(b, k, 2), 0.1 + torch.rand(b, k, 2) * 0.2
    core = sa.core
    keys, values = core.keys_values(x)
    with torch.no_grad():
        u_new = sa._step(u, p, sigma, keys, values, fg)[0]
        attn = sa.logits(u, p, sigma, keys).softmax(dim=1)
        w = attn * torch.cat([fg[:, None].expand(-1, k - 1, -1), torch.ones_like(fg)[:, None]], 1)
        w = (w + core.cfg.eps) / (w + core.cfg.eps).sum(-1, keepdim=True)
        rel = ((sa.coords[None, None]
                - p[:, :, None]) / sigma[:, :, None]).clamp(-REL_RANGE, REL_RANGE)
        updates = torch.einsum("bkn,bnd->bkd", w,
                               values) + torch.einsum("bkn,bknd->bkd", w, sa.rel(rel))
        want = core.gru(updates.reshape(-1, 8), u.reshape(-1, 8)).reshape(b, k, 8)
        want = want + core.mlp(core.norm_mlp(want))
    assert torch.allclose(u_new, want, atol=1e-5)


def test_logits_and_locate_follow_their_definitions():
    """Logits: a q.k + the Gaussian log-prior -s/2 |(x - p) / sigma|^2; locate: mean and spread of
    owned foreground."""
    from ha_perception.spatial.attention import SpatialConfig, SpatialSlotAttention

    torch.manual_seed(1)
    sa = SpatialSlotAttention(SLOTS, 6, 8, SpatialConfig()).eval()
    b, k, n = 2, 4, 64
    u, keys, fg = torch.randn(b, k, 8), torch.randn(b, n, 8), (torch.rand(b, n) > 0.5).float()
    p, sigma = torch.rand(b, k, 2), 0.05 + torch.rand(b, k, 2) * 0.2
    with torch.no_grad():
        got = sa.logits(u, p, sigma, keys)
        q = sa.core.to_q(sa.core.norm_slots(u))
        app = sa.log_appearance.exp() * torch.einsum("bnd,bkd->bkn", keys, q)
        rel = (sa.coords[None, None] - p[:, :, None]) / sigma[:, :, None]
        prior = -0.5 * sa.log_spatial.exp() * (rel ** 2).sum(-1)
        prior[:, -1] = sa.background_logit
        assert torch.allclose(got, app + prior, atol=1e-3, rtol=1e-5)
        attn = got.softmax(1)
        p_new, s_new = sa.locate(attn, fg, p[:, :-1], sigma[:, :-1])  # the object slots'
    own = attn * (attn == attn.max(1, keepdim=True).values).float() * fg[:, None]
    assert p_new.shape == s_new.shape == (b, k - 1, 2)
    for i in range(b):
        for j in range(k - 1):
            wgt = own[i, j]
            if wgt.sum() > 1e-3:
                wgt = wgt / wgt.sum()
                mean = (wgt[:, None] * sa.coords).sum(0)
                std = ((wgt[:, None] * (sa.coords
                                        - mean) ** 2).sum(0) + 1e-9).sqrt().clamp(*sa.sigma_bounds)
                assert torch.allclose(p_new[i, j], mean,
                                      atol=1e-5) and torch.allclose(s_new[i, j], std, atol=1e-4)
            else:
                assert torch.equal(p_new[i, j], p[i, j]) and torch.equal(s_new[i, j], sigma[i, j])


def test_the_expanded_prior_has_the_gradients_of_its_definition():
    """Training goes through the expanded quadratic: its gradients in p and sigma are the direct
    form's."""
    from ha_perception.spatial.attention import SpatialConfig, SpatialSlotAttention

    torch.manual_seed(2)
    sa = SpatialSlotAttention(SLOTS, 6, 8, SpatialConfig())
    u, keys = torch.randn(2, 4, 8), torch.randn(2, 64, 8)
    weights = torch.randn(2, 4, 64)
    grads = []
    for direct in (False, True):
        p = torch.rand(2, 4, 2, generator=torch.Generator().manual_seed(3)).requires_grad_()
        sigma = (0.05 + 0.2 * torch.rand(2, 4, 2, generator=torch.Generator().manual_seed(
            4))).requires_grad_()
        if direct:
            rel = (sa.coords[None, None] - p[:, :, None]) / sigma[:, :, None]
            prior = -0.5 * sa.log_spatial.exp() * (rel ** 2).sum(-1)
            q = sa.core.to_q(sa.core.norm_slots(u))
            out = sa.log_appearance.exp() * torch.einsum("bnd,bkd->bkn", keys, q)
            out = out + torch.cat([prior[:, :-1], sa.background_logit.expand_as(prior[:, -1:])], 1)
        else:
            out = sa.logits(u, p, sigma, keys)
        (out * weights).sum().backward()
        grads.append((p.grad.clone(), sigma.grad.clone()))
    for got, want in zip(*grads):
        assert torch.allclose(got, want, rtol=1e-4, atol=1e-3)
    assert grads[0][0][:, -1].abs().max() == 0  # the background slot's position gets no gradient


def test_small_components_take_the_seeds_the_blobs_leave_empty():
    """A token-sized blob gets its seed; with ``small_mass`` an object whose pixels half-cover no
    token (fg <= 1/2 in each) takes an empty seed, the heaviest first, above the threshold."""
    g = 16
    fg = squares(g, [(2, 6, 2, 6)])
    fg[0, 10 * g + 10], fg[0, 10 * g + 11] = 0.5, 0.25  # a small object: 3 pixels of 2 x 2 tokens
    fg[0, 3 * g + 13] = 0.25  # a one-pixel speck
    off, _ = seed_slots(fg, grid_coords(g), 3, 8, 0.5 / g, 0.25, 12.0)  # no splits
    assert (off[0, 1:] == EMPTY_POSITION).all()  # the blobs alone: one seed
    on, sigma = seed_slots(fg, grid_coords(g), 3, 8, 0.5 / g, 0.25, 12.0, small_mass=0.5)
    xy = grid_coords(g)
    want = (xy[10 * g + 10] * 0.5 + xy[10 * g + 11] * 0.25) / 0.75
    assert on[0, 0].tolist() == pytest.approx(centre(g, 2, 6, 2, 6), abs=1e-6)
    assert on[0, 1].tolist() == pytest.approx(want.tolist(), abs=1e-6)
    assert sigma[0, 1].min().item() >= 0.5 / g  # clipped like every seed's spread
    assert (on[0, 2] == EMPTY_POSITION).all()  # the speck is below small_mass
    low, _ = seed_slots(fg, grid_coords(g), 3, 8, 0.5 / g, 0.25, 12.0, small_mass=0.25)
    assert low[0, 2].tolist() == pytest.approx(xy[3 * g + 13].tolist(), abs=1e-6)
    # a partly covered token touching a blob is that blob's, not a small object
    fg2 = squares(g, [(2, 6, 2, 6)])
    fg2[0, 6 * g + 3] = 0.5
    touching, _ = seed_slots(fg2, grid_coords(g), 2, 8, 0.5 / g, 0.25, 12.0,
                             small_mass=0.25)
    assert (touching[0, 1] == EMPTY_POSITION).all()


def test_fill_gives_the_seeds_left_empty_to_a_blob_of_touching_objects():
    """A 16-token object with a 4-token one beside it is one blob whose half (10 tokens) is below
    the split rule's 0.75 x 16: its second seed stays empty unless ``fill``; then the blob is cut
    in two and the small object's side gets a seed. A seed still goes to a small object first."""
    g = 16
    fg = squares(g, [(2, 6, 2, 6), (3, 5, 6, 8)])  # 4 x 4 tokens, 2 x 2 touching its right side
    args = (grid_coords(g), 2, 8, 0.5 / g, 0.25, 0.75 * 16)
    off, _ = seed_slots(fg, *args)
    assert (off[0, 1] == EMPTY_POSITION).all()
    on, sigma = seed_slots(fg, *args, fill=True)
    assert (on[0] >= 0).all() and (sigma[0] > 10 * EMPTY_SIGMA).all()
    assert max(on[0, :, 0].tolist()) > 6 / g  # one seed right of the large object's centre
    assert on[0, :, 0].min().item() < centre(g, 2, 6, 2, 6)[0]
    # a 2 x 2-pixel object elsewhere (no blob token) takes the spare seed before the blob does
    fg[0, 12 * g + 12] = 0.5
    small, _ = seed_slots(fg, *args, small_mass=0.25, fill=True)
    blob = grid_coords(g)[fg[0] == 1].mean(0)  # the blob's mean, with its one seed
    assert small[0, 0].tolist() == pytest.approx(blob.tolist(), abs=1e-6)
    assert small[0, 1].tolist() == pytest.approx(grid_coords(g)[12 * g + 12].tolist(), abs=1e-6)
    # nothing to fill: one seed per token at most
    dot = squares(g, [(7, 8, 7, 8)])
    p, _ = seed_slots(dot, grid_coords(g), 3, 8, 0.5 / g, 0.25, fill=True)
    assert (p[0, :, 0] >= 0).sum().item() == 1


def test_fill_seeds_is_an_inference_setting():
    cfg = tiny_spatial()
    sp = dataclasses.replace(cfg.spatial, infer_fill_seeds=True, object_mass=16.0)
    model = build_model(dataclasses.replace(cfg, spatial=sp))
    sa = model.slot_attention
    fg = squares(16, [(2, 6, 2, 6), (3, 5, 6, 8)])
    model.train()
    _, _, sigma = sa.initial_state(fg, 3)
    assert (sigma[0, 1] < 10 * EMPTY_SIGMA).all()  # training seeds as before
    model.eval()
    _, _, sigma = sa.initial_state(fg, 3)
    assert (sigma[0, :2] > 10 * EMPTY_SIGMA).all()


def test_identity_features_extend_z_with_colour_and_area_outside_training():
    from ha_perception.api import Perception

    cfg = tiny_spatial()
    plain = Perception(build_model(cfg))
    torch.manual_seed(0)
    sp = dataclasses.replace(cfg.spatial, align_colour=10.0, align_area=2.0)
    model = build_model(dataclasses.replace(cfg, spatial=sp))
    model.set_background(torch.zeros(4, 16, 16, 3, dtype=torch.uint8))
    perception = Perception(model)
    assert (plain.z_dim, perception.z_dim) == (8, 12) and model.identity_extra == 4
    images = np.zeros((1, 16, 16, 3), np.uint8)
    images[0, 2:6, 2:6] = (200, 30, 30)  # 16 pixels
    images[0, 9:11, 8:12] = (30, 200, 30)  # 8 pixels
    ent = perception.encode(images, num_slots=3)
    assert ent.z.shape == (1, 3, 12) and ent.s.shape == (1, 3, 4)
    extra = ent.z[0, :, 8:]
    red = int(np.argmax(extra[:2, 0]))  # the slot on the red square, then the green one
    x = images[0].astype(np.float64) / 255.0
    attn = ent.attn[0].reshape(3, 16, 16)
    for slot, box in ((red, (slice(2, 6), slice(2, 6))), (1 - red, (slice(9, 11), slice(8, 12)))):
        fgpx = np.zeros((16, 16))
        fgpx[box] = 1.0
        held = (attn[slot] * fgpx).sum()
        colour = (attn[slot][..., None] * fgpx[..., None] * x).sum((0, 1)) / held
        np.testing.assert_allclose(extra[slot, :3], 10.0 * colour, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(extra[slot, 3], 2.0 * np.log1p(held), rtol=1e-4)
    # the learned z is the same as without the features
    np.testing.assert_array_equal(ent.z[..., :8], Perception(model).encode(
        images, num_slots=3).z[..., :8])
    with pytest.raises(Exception, match="align_area"):
        dataclasses.replace(sp, align_area=-1.0)
