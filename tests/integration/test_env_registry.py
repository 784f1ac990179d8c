"""One env registry (ha_msgs_py.envs): every package takes env names and per-env constants
from it."""
import inspect

import gymnasium as gym
import pytest

from ha_msgs_py.envs import DEFAULT_ENV, ENV_NAMES, ENVS, env_spec
from ha_msgs_py.errors import UsageError


def test_every_registered_name_is_a_gymnasium_env_with_the_registry_constants():
    from ha_sim_bridge.envs import ENTRY_POINTS, env_id

    assert set(ENTRY_POINTS) == set(ENV_NAMES) and DEFAULT_ENV in ENV_NAMES
    for name, spec in ENVS.items():
        assert env_id(name) == env_id(spec.gym_id) == spec.gym_id
        module, cls = gym.registry[spec.gym_id].entry_point.split(":")
        env_cls = getattr(__import__(module, fromlist=[cls]), cls)
        assert env_cls.oracle_state == spec.oracle_state
        assert inspect.signature(env_cls).parameters["image_size"].default == spec.image_size, name


def test_unknown_names_are_refused_in_one_line():
    with pytest.raises(UsageError, match=r"^unknown env 'x'; choose one of block-rearrange, "
                                         r"block-stack, tabletop-rearrange, "
                                         r"tabletop-rearrange-continuous$"):
        env_spec("x")


def test_the_packages_take_their_per_env_constants_from_the_registry():
    from ha_lab.reports.comparison import PAPER
    from ha_lab.reports.tables import CLUSTERS
    from ha_perception.config import CPU_INPUT, named_config
    from ha_planner.control import ControlConfig
    from ha_planner.graph_meta import GraphConfig

    assert set(CLUSTERS) == set(ENV_NAMES)
    assert {env for env, _ in PAPER} == {n for n, s in ENVS.items() if s.in_paper}
    assert set(CPU_INPUT) == {s.checkpoint_env for s in ENVS.values()}
    for name, spec in ENVS.items():
        graph = GraphConfig.for_env(name)
        got = (graph.representation, graph.num_clusters)
        assert got == (spec.representation, spec.num_clusters)
        assert ControlConfig.for_env(name).use_preconditions is spec.preconditions
        assert named_config("paper", name)[0].image_size == spec.image_size
        assert (named_config("cpu", name)[0].image_size, named_config("cpu", name)[0].patch) == (
            CPU_INPUT[spec.checkpoint_env])


def test_the_registry_holds_the_papers_and_the_envs_constants():
    """Literal values (Table 6 / 7, App. B.3 and D): the wiring tests above would pass on a wrong
    registry."""
    got = {s.name: (s.gym_id, s.simulator, s.image_size, s.oracle_state, s.representation,
                    s.num_clusters, s.preconditions, s.collector, s.checkpoint_env, s.in_paper)
           for s in ENVS.values()}
    assert got == {
        "block-rearrange": ("HA/BlockRearrange-v0", "PyBullet", 64, "xy", "attn", 30, False,
                            "random", "block-rearrange", True),
        "block-stack": ("HA/BlockStack-v0", "PyBullet", 96, "xyz-level", "attn", 47, True,
                        "random", "block-stack", True),
        "tabletop-rearrange": ("HA/TabletopRearrange-v0", "MuJoCo", 64, "xy", "s", 45, False,
                               "demonstration", "tabletop-rearrange", True),
        "tabletop-rearrange-continuous": ("HA/TabletopRearrangeContinuous-v0", "MuJoCo", 64, "xy",
                                          "s", 45, False, "random", "tabletop-rearrange", False),
    }


def test_look_alike_envs_share_the_shipped_checkpoint():
    from ha_perception.api import default_checkpoint

    assert default_checkpoint("tabletop-rearrange-continuous") == default_checkpoint(
        "tabletop-rearrange")
    assert default_checkpoint("tabletop-rearrange").name == "tabletop-rearrange"
    assert default_checkpoint("block-stack").name == "block-stack"
