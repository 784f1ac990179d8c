"""Ground-truth metrics of dSLATE: FG-ARI, isolate accuracy, align accuracy (by hand)."""
import numpy as np
import pytest

from ha_perception.metrics import (
    align_accuracy,
    cover_slots,
    fg_ari,
    isolate_accuracy,
    upsample_masks,
)


def _onehot(labels: np.ndarray, k: int) -> np.ndarray:
    return np.moveaxis(np.eye(k)[labels], -1, 1)  # [B, H, W] -> [B, K, H, W]


def test_fg_ari_perfect_and_permutation_invariant():
    seg = np.array([[[-1, 0, 0, 1], [-1, 0, 1, 1], [2, 2, -1, -1], [2, 2, -1, -1]]])
    labels = np.where(seg < 0, 3, seg)
    assert fg_ari(seg, _onehot(labels, 4))[0] == pytest.approx(1.0)
    perm = np.array([2, 0, 3, 1])[labels]  # relabelled slots
    assert fg_ari(seg, _onehot(perm, 4))[0] == pytest.approx(1.0)


def test_fg_ari_ignores_background_and_scores_merges_low():
    seg = np.array([[[0, 0, 1, 1], [0, 0, 1, 1], [-1, -1, -1, -1], [-1, -1, -1, -1]]])
    # background predicted as anything: still perfect on the foreground
    labels = np.array([[[0, 0, 1, 1], [0, 0, 1, 1], [0, 1, 0, 1], [1, 0, 1, 0]]])
    assert fg_ari(seg, _onehot(labels, 2))[0] == pytest.approx(1.0)
    merged = np.zeros_like(labels)  # both objects in one slot
    assert fg_ari(seg, _onehot(merged, 2))[0] == pytest.approx(0.0)
    # hand-computed: true {0,0,0,0,1,1,1,1}, pred {0,0,0,1,1,1,1,1} -> ARI = 0.5 (see below)
    pred = np.array([[[0, 0, 1, 1], [0, 1, 1, 1], [0, 0, 0, 0], [0, 0, 0, 0]]])
    # contingency [[3,1],[0,4]]: index=3+6=9, a=6+6=12, b=3+10=13, E=12*13/28, max=12.5
    expected = (9 - 12 * 13 / 28) / (12.5 - 12 * 13 / 28)
    assert fg_ari(seg, _onehot(pred, 2))[0] == pytest.approx(expected)


def test_fg_ari_no_foreground_is_nan():
    seg = -np.ones((1, 4, 4), int)
    assert np.isnan(fg_ari(seg, np.ones((1, 2, 4, 4)))[0])


def test_upsample_masks_preserves_constant_and_partition():
    # [2, 3, 16]
    attn = np.random.default_rng(0).dirichlet(np.ones(3), size=(2, 16)).transpose(0, 2, 1)
    up = upsample_masks(attn, 16)
    assert up.shape == (2, 3, 16, 16)
    np.testing.assert_allclose(up.sum(1), 1.0, atol=1e-5)
    np.testing.assert_allclose(upsample_masks(np.full((1, 1, 4), 0.3), 8), 0.3, atol=1e-6)


def test_isolate_and_cover():
    obj = np.zeros((1, 2, 4))
    obj[0, 0, 0] = obj[0, 1, 3] = 1.0
    attn = np.array([[[0.0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 1, 0]]])  # slot 1 covers object 0
    assert cover_slots(attn, obj).tolist() == [[1, 0]]
    before = attn
    after = np.array([[[0.0, 0, 0, 1], [0, 1, 0, 0], [1, 0, 1, 0]]])  # slot 1 moved
    assert isolate_accuracy(before, after, np.array([1])) == 1.0
    assert isolate_accuracy(before, after, np.array([0])) == 0.0


def test_align_accuracy_hungarian_on_z():
    z_cur = np.array([[[1.0, 0, 0], [0, 1, 0], [0, 0, 1]]])
    z_goal = z_cur[:, [2, 0, 1]]  # slots reordered in the goal image
    cover_cur = np.array([[0, 1, 2]])
    cover_goal = np.array([[1, 2, 0]])  # object o sits in slot cover_goal[o] of the goal image
    assert align_accuracy(z_cur, z_goal, cover_cur, cover_goal) == 1.0
    assert align_accuracy(z_cur, z_goal, cover_cur, np.array([[0, 1, 2]])) == 0.0
    # two objects in one slot never count as aligned
    assert align_accuracy(z_cur, z_cur, np.array([[0, 0, 2]]),
                          np.array([[0, 0, 2]])) == pytest.approx(1 / 3)
    # only the scored objects count: object 2 is wrong, the others right
    assert align_accuracy(z_cur, z_cur, cover_cur, np.array([[0, 1, 0]]),
                          np.array([[True, True, False]])) == 1.0
    assert align_accuracy(z_cur, z_cur, cover_cur, np.array([[0, 1, 0]])) == pytest.approx(2 / 3)


def test_align_accuracy_uses_the_cost_of_control_align():
    """Euclidean, not cosine: these z pair differently under the two costs."""
    from ha_msgs_py.entities import Entities
    from ha_planner.control import align

    rng = np.random.default_rng(0)
    for _ in range(50):
        zc, zg = rng.normal(size=(2, 5, 3)) * rng.uniform(0.2, 3.0, size=(2, 5, 1))
        empty = np.zeros((5, 0), np.float32)
        perm = align(Entities(zc.astype(np.float32), empty, empty),
                     Entities(zg.astype(np.float32), empty, empty))
        # goal slot k holds object k; the metric says which current slot it must pair with
        assert align_accuracy(zc[None], zg[None], perm[None], np.arange(5)[None]) == 1.0


def test_align_accuracy_oracle_entities_one_shuffled_chance():
    from ha_sim_bridge.envs import make_env
    from ha_sim_bridge.oracle import current_entities, goal_entities

    env = make_env("block-rearrange", num_objects=4)
    rng = np.random.default_rng(1)
    right, shuffled = [], []
    for seed in range(40):
        _, info = env.reset(seed=seed)
        cur, goal = current_entities(info), goal_entities(info)
        objects_cur = (info["segmentation"][None] == np.arange(4)[:, None, None]).reshape(4, -1)
        objects_goal = (info["goal_segmentation"][None] == np.arange(4)[:, None, None]).reshape(
            4, -1)
        token = lambda m: m.reshape(4, 16, 4, 16, 4).mean((2, 4)).reshape(4, -1)  # noqa: E731
        cc = cover_slots(cur.attn[None], token(objects_cur)[None])
        cg = cover_slots(goal.attn[None], token(objects_goal)[None])
        right.append(align_accuracy(cur.z[None], goal.z[None], cc, cg))
        shuffled.append(align_accuracy(cur.z[None], rng.permutation(goal.z)[None], cc, cg))
    env.close()
    assert np.mean(right) == 1.0
    assert np.mean(shuffled) < 0.35  # chance is 1/5 with K = 5 slots
