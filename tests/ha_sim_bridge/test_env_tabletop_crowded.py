"""tabletop random moves on a crowded table: the lattice fallback, and the no-op when nothing
fits."""
from functools import partial

import numpy as np

from ha_sim_bridge.envs import make_env


class _RandomSpotsOffTheTable:
    """The env's generator, except that the 256 random candidate spots of a move all miss the
    table."""

    def __init__(self, rng):
        self.rng = rng

    def uniform(self, low=0.0, high=1.0, size=None):
        if size == (256, 2):
            return np.full(size, 10.0)
        return self.rng.uniform(low, high, size)

    def __getattr__(self, name):
        return getattr(self.rng, name)


ENV = partial(make_env, "tabletop-rearrange-continuous", num_objects=4, mesh_set="shapes")


def test_no_random_spot_free_falls_back_to_a_shuffled_1cm_lattice(env):
    env.reset(seed=0)
    env.np_random = _RandomSpotsOffTheTable(env.np_random)
    places = []
    for _ in range(4):
        before = env.task.positions.copy()
        a = env.random_move_action()
        place = (a[:3] + a[3:]).astype(np.float64)
        # a lattice point
        assert np.allclose(place[:2] * 100, np.round(place[:2] * 100), atol=1e-3)
        i = int(np.argmin(np.linalg.norm(before[:, :2] - a[:2], axis=1)))
        assert abs(place[2] - before[i, 2]) < 1e-6
        _, _, _, _, info = env.step(a)
        assert info["action_status"] == "moved"
        places.append(place[:2])
    # shuffled, not the lattice's first free point
    assert len({tuple(np.round(p, 3)) for p in places}) == 4


def test_nothing_fits_anywhere_gives_an_unchanged_no_op(env):
    env.reset(seed=1)
    env.np_random = _RandomSpotsOffTheTable(env.np_random)
    # no centre keeps any footprint on the table
    fit, env._fit = env._fit, np.full_like(env._fit, -1.0)
    before = env.task.positions.copy()
    a = env.random_move_action()
    # object 0 put back where it is
    assert np.allclose(a[:3], before[0]) and np.allclose(a[3:], 0.0)
    env._fit = fit
    _, _, _, _, info = env.step(a)
    assert info["action_status"] == "unchanged" and np.array_equal(env.task.positions, before)
