"""Every env's random dataset move moves an object: the offline data holds no no-op steps."""
import pytest

from ha_msgs_py.envs import ENV_NAMES
from ha_sim_bridge.envs import make_env


@pytest.mark.parametrize("name", ENV_NAMES)
def test_random_moves_always_move(name):
    kwargs = {"mesh_set": "shapes"} if name.startswith("tabletop") else {}
    with make_env(name, num_objects=4, **kwargs) as env:
        env.reset(seed=4)
        for _ in range(20):
            _, _, _, _, info = env.step(env.random_move_action())
            assert info["action_status"] == "moved"
