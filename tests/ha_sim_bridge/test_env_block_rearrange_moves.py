"""block-rearrange's dataset moves: a jittered pick on the cube (both sides, height kept), a free
cell."""
import numpy as np

from ha_sim_bridge.envs import make_env


def test_random_moves_pick_within_a_centimetre_on_both_sides_and_place_on_a_free_cell():
    env = make_env("block-rearrange", num_objects=5)
    offsets = []
    try:
        for seed in range(4):
            env.reset(seed=seed)
            for _ in range(8):
                before = env.task.positions.copy()
                a = env.random_move_action().astype(np.float64)
                i = int(np.argmin(np.linalg.norm(before[:, :2] - a[:2], axis=1)))
                offsets.append(a[:3] - before[i])
                place = a[:3] + a[3:]
                # a cell centre
                assert np.any(np.all(np.isclose(env.cells, place, atol=1e-6), axis=1))
                # a free one
                assert not np.any(np.all(np.isclose(before, place, atol=1e-6), axis=1))
                _, _, _, _, info = env.step(a.astype(np.float32))
                assert (info["action_status"] == "moved"
                        and np.allclose(env.task.positions[i], place, atol=1e-6))
    finally:
        env.close()
    offsets = np.array(offsets)
    assert np.all(np.abs(offsets[:, :2]) <= 0.01 + 1e-6) and np.all(np.abs(offsets[:, 2]) < 1e-6)
    assert (offsets[:,
                    :2] > 0.002).any(axis=0).all() and (offsets[:, :2] < -0.002).any(axis=0).all()
