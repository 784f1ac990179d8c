"""Oracle entities from ground truth."""
import numpy as np
import pytest

from ha_sim_bridge.envs import make_env
from ha_sim_bridge.oracle import current_entities, dataset_entities, goal_entities, token_masks


def test_token_masks_by_hand():
    seg = -np.ones((8, 8), int)
    seg[0:4, 0:4] = 0  # object 0 fills token (0, 0)
    seg[4:6, 4:8] = 1  # object 1 fills half of token (1, 1)
    m = token_masks(seg, 2, token_size=4)
    assert m.shape == (3, 4)
    assert np.allclose(m[0], [1, 0, 0, 0]) and np.allclose(m[1], [0, 0, 0, 0.5])
    assert np.allclose(m.sum(0), 1.0)


def test_current_and_goal_entities_layout():
    env = make_env("block-rearrange", num_objects=5, setting="partial")
    _, info = env.reset(seed=0)
    cur, goal = current_entities(info, 8), goal_entities(info, 8)
    assert cur.z.shape == (8, 11) and cur.attn.shape == (8, 256)
    assert np.array_equal(cur.present(), [True] * 6 + [False] * 2)  # 5 objects + background
    c = int(info["constrained"].sum())
    assert goal.present().sum() == c + 1
    assert np.allclose(cur.attn.sum(0), 1.0)  # objects + background cover every token once
    assert np.allclose(cur.z[:5, :3], info["colors"])
    assert info["oracle_state"] == "xy" and cur.s.shape == (8, 2)
    low, high = info["workspace_low"][:2], info["workspace_high"][:2]
    np.testing.assert_allclose(cur.s[:5], 2 * (info["positions"][:, :2] - low) / (high - low) - 1,
                               atol=1e-6)
    with pytest.raises(ValueError, match="slots"):
        current_entities(info, 5)
    env.close()


def test_dataset_entities_match_per_frame(tmp_path):
    from ha_sim_bridge.dataset import generate

    ds = generate("block-rearrange", tmp_path / "d", episodes=2, num_objects=4, progress=False)
    a = ds.load()
    ents = dataset_entities(a, ds.meta["workspace_low"], ds.meta["workspace_high"], num_slots=6,
                            state="xy")
    assert ents.attn.shape == (2, 5, 6, 256)
    # the moved object's state changes, the others' do not
    ds_ = np.abs(np.diff(ents.s, axis=1)).sum(-1)  # [E, T-1, K]
    assert np.array_equal(np.argmax(ds_, -1), a["moved"])


@pytest.mark.parametrize("name, layout, width",
                         [("block-rearrange", "xy", 2), ("block-stack", "xyz-level", 4),
                          ("tabletop-rearrange", "xy", 2)])
def test_each_env_names_its_oracle_state(name, layout, width):
    """Rearrange states are table locations (x, y); block-stack keeps z and the stack level."""
    from ha_msgs_py.envs import env_spec

    assert env_spec(name).oracle_state == layout
    with make_env(name, num_objects=3) as env:
        _, info = env.reset(seed=0)
        assert info["oracle_state"] == layout
        cur = current_entities(info)
        assert cur.s.shape == (4, width) and goal_entities(info).s.shape == (4, width)
        low, high = info["workspace_low"], info["workspace_high"]
        want = 2 * (info["positions"] - low) / (high - low) - 1
        np.testing.assert_allclose(cur.s[:3, :2], want[:, :2], atol=1e-6)
        if width == 4:
            np.testing.assert_allclose(cur.s[:3, 2], want[:, 2], atol=1e-6)
            np.testing.assert_allclose(cur.s[:3, 3], info["heights"] / 4.0, atol=1e-6)


def test_an_unknown_oracle_state_is_refused():
    with make_env("block-rearrange", num_objects=2) as env:
        _, info = env.reset(seed=0)
        with pytest.raises(ValueError) as err:
            current_entities({**info, "oracle_state": "xyz"})
        assert str(err.value) == "unknown oracle state 'xyz'; choose one of xy, xyz-level"
