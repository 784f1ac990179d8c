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
                                          "s", 45, False, "random",
                                          "tabletop-rearrange-continuous", False),
    }


def test_every_env_has_its_own_shipped_checkpoint_trained_on_it():
    """Issue 38: the fixed-grid tabletop env's look changed (the fork's placement area, a wider
    table, the 256-pixel render), so it no longer shares the continuous variant's weights."""
    from ha_perception import checkpoint as ckpt
    from ha_perception.api import default_checkpoint

    for name in ENVS:
        directory = default_checkpoint(name)
        assert directory.name == name
        assert ckpt.read_config(directory)["env"] == name


def test_object_counts_one_rule_per_env_for_the_cli_the_envs_and_the_sim_bridge():
    """Issue #28: the sim bridge accepted ``objects:=64`` (inside its declared 1..64), then every
    reset failed. The env's own limit is the registry's, and every front end uses it."""
    from ha_msgs_py.envs import check_objects
    from ha_sim_bridge.envs import make_env
    from ha_sim_bridge.envs.block_rearrange import BlockRearrangeEnv
    from ha_sim_bridge.envs.block_stack import BlockStackEnv
    from ha_sim_bridge.node_params import SimBridgeConfig

    assert {n: s.max_objects for n, s in ENVS.items()} == {
        "block-rearrange": 15, "block-stack": 15, "tabletop-rearrange": 40,
        "tabletop-rearrange-continuous": 40}
    # the block envs' geometry: a free cell (place) to move through
    assert ENVS["block-rearrange"].max_objects == BlockRearrangeEnv.grid ** 2 - 1
    assert (ENVS["block-stack"].max_objects
            == BlockStackEnv.columns * BlockStackEnv.max_height - 1)
    assert check_objects("block-stack", 15) == 15
    for bad in (0, 16, -2, 2.5, True, "3"):
        with pytest.raises(UsageError, match=r"^objects: block-stack holds 1\.\.15 objects, got "):
            check_objects("block-stack", bad)
    with pytest.raises(UsageError, match=r"^objects: block-rearrange holds 1\.\.15 objects, "
                                         r"got 64$"):
        SimBridgeConfig(objects=64)
    assert SimBridgeConfig(env="tabletop-rearrange", objects=40).objects == 40
    with pytest.raises(UsageError, match=r"^num_objects: block-rearrange holds 1\.\.15 objects, "
                                         r"got 16$"):
        make_env("block-rearrange", num_objects=16)


def test_image_sizes_one_rule_for_the_envs_and_both_nodes():
    from ha_msgs_py.envs import check_image_size
    from ha_perception.node_params import PerceptionConfig
    from ha_sim_bridge.envs import make_env
    from ha_sim_bridge.node_params import SimBridgeConfig

    assert check_image_size(32) == 32 and check_image_size(0, allow_zero=True) == 0
    for bad in (10, 0, -8, 2, 6.0):
        with pytest.raises(UsageError, match=r"^image_size must be a positive multiple of 4, "):
            check_image_size(bad)
    for config in (SimBridgeConfig, PerceptionConfig):
        with pytest.raises(UsageError, match=r"^image_size must be a positive multiple of 4 "
                                             r"\(or 0\), got 10$"):
            config(image_size=10)
        # unset: the env's own, from the registry (issue 37: a re-declared 64 broke block-stack)
        assert config(image_size=0).image_side == 64
        assert config(env="block-stack").image_side == 96
        assert config(env="block-stack", image_size=32).image_side == 32
    assert PerceptionConfig(image_size=-1).image_side is None  # any square image
    with pytest.raises(UsageError, match=r"^image_size must be a positive multiple of 4, got -8"):
        make_env("block-rearrange", image_size=-8)
