"""The env base class: exact refusals of bad arguments, the partial setting's subset sizes, and
the reset's status and info fields."""
from __future__ import annotations

import numpy as np
import pytest

from ha_msgs_py.errors import UsageError
from ha_sim_bridge.envs import make_env


@pytest.mark.parametrize("kwargs,message", [
    ({"setting": "some"}, "setting must be 'complete' or 'partial', got 'some'"),
    ({"render_mode": "rgb"}, "unsupported render_mode 'rgb'"),
    ({"horizon_factor": 0.0}, "horizon_factor must be a finite number > 0, got 0.0"),
    ({"horizon_factor": -1.0}, "horizon_factor must be a finite number > 0, got -1.0"),
    ({"horizon_factor": float("nan")}, "horizon_factor must be a finite number > 0, got nan"),
    ({"image_size": -8}, "image_size must be a positive multiple of 4, got -8"),
    ({"image_size": 0}, "image_size must be a positive multiple of 4, got 0"),
])
def test_bad_arguments_are_refused_exactly(kwargs, message):
    from ha_sim_bridge.envs.block_rearrange import BlockRearrangeEnv

    with pytest.raises(UsageError) as err:
        BlockRearrangeEnv(**kwargs)  # not through gym.make, which handles some render modes itself
    assert str(err.value) == message


def test_no_objects_is_refused_by_the_env_registry_rule():
    with pytest.raises(UsageError) as err:
        make_env("tabletop-rearrange", num_objects=0, mesh_set="shapes")
    assert str(err.value) == "num_objects: tabletop-rearrange holds 1..40 objects, got 0"


def test_a_horizon_factor_below_1_is_allowed():
    with make_env("block-rearrange", num_objects=4, horizon_factor=0.5) as env:
        _, info = env.reset(seed=0)
        assert info["horizon"] == max(1, int(np.ceil(0.5 * info["min_steps"])))


def test_reset_status_and_info_fields():
    with make_env("block-rearrange", num_objects=3) as env:
        _, info = env.reset(seed=0)
        assert info["action_status"] == "reset"
        assert (info["goal_threshold"] == env.goal_threshold
                and info["pick_threshold"] == env.pick_threshold)
        assert (info["workspace_low"].dtype == np.float32
                and info["workspace_high"].dtype == np.float32)


def test_partial_subsets_are_distinct_objects_of_every_size():
    """In the partial setting k ~ U{1, ..., N-1} distinct objects are constrained; one object is
    always constrained."""
    with make_env("block-rearrange", num_objects=5, setting="partial") as env:
        sizes = np.array([int(env.reset(seed=s)[1]["constrained"].sum()) for s in range(400)])
    assert set(sizes.tolist()) == {1, 2, 3, 4}
    for k in (1, 2, 3, 4):
        assert abs(np.mean(sizes == k) - 0.25) < 0.07, k
    with make_env("block-rearrange", num_objects=1, setting="partial") as one:
        assert one.reset(seed=0)[1]["constrained"].tolist() == [True]
