"""Each config field is declared once: every field of TrainConfig, EvalConfig and the three node
configs reaches exactly one ``ha`` flag or ROS parameter, derived from the dataclass."""
import argparse
from dataclasses import fields

import pytest

from ha_lab.cli import build_parser
from ha_lab.eval.config import EvalConfig
from ha_msgs_py.fields import flag_name
from ha_msgs_py.params import Param
from ha_perception.node_params import PARAMS as PERCEPTION_PARAMS
from ha_perception.node_params import PerceptionConfig
from ha_perception.training.config import TrainConfig
from ha_planner.node_params import PARAMS as PLANNER_PARAMS
from ha_planner.node_params import PlannerConfig


def _subparser(name: str) -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


@pytest.mark.parametrize("command, cls", [("train", TrainConfig), ("eval", EvalConfig)])
def test_every_config_field_is_exactly_one_flag_of_its_command(command, cls):
    actions = [a for a in _subparser(command)._actions if a.dest != "help"]
    for f in fields(cls):
        mine = [a for a in actions if a.dest == f.name]
        assert len(mine) == 1, f"{command}: field {f.name} reaches {len(mine)} flags"
        flag = mine[0]
        assert flag_name(f.name) in flag.option_strings
        assert flag.help == f.metadata["help"], f"{command} --{f.name}: help not from the field"
        assert (flag.choices is None) == (f.metadata["choices"] is None)
        if f.metadata["choices"] is not None:
            assert tuple(flag.choices) == f.metadata["choices"]
    dests = [a.dest for a in actions]
    assert len(dests) == len(set(dests)), "a destination is set by two flags"


def test_train_flags_build_the_overrides_and_eval_flags_build_the_config():
    train = _subparser("train").parse_args(["--env", "block-stack", "--data", "d", "--out", "o",
                                            "--lr", "0.5", "--lr-decay", "none", "--steps", "3"])
    overrides = {f.name: getattr(train, f.name) for f in fields(TrainConfig)}
    given = {k: v for k, v in overrides.items() if v is not None}
    assert given == {"lr": 0.5, "lr_decay": "none", "steps": 3}
    ev = _subparser("eval").parse_args(["--env", "block-stack", "--out", "o", "--objects", "3",
                                        "9", "--no-progress", "--image-size", "32"])
    got = (ev.objects, ev.progress, ev.image_size, ev.episodes)
    assert got == ([3, 9], False, 32, EvalConfig().episodes)


def _sim_bridge_params():
    pytest.importorskip("rclpy")
    from ha_sim_bridge.node import PARAMS
    from ha_sim_bridge.session import SimBridgeConfig

    return PARAMS, SimBridgeConfig


@pytest.mark.parametrize("node", ["planner", "perception", "sim_bridge"])
def test_every_node_config_field_is_exactly_one_ros_parameter(node):
    params, cls = {"planner": lambda: (PLANNER_PARAMS, PlannerConfig),
                   "perception": lambda: (PERCEPTION_PARAMS, PerceptionConfig),
                   "sim_bridge": _sim_bridge_params}[node]()
    assert list(params) == [f.name for f in fields(cls)]
    for f in fields(cls):
        meta = f.metadata
        expected = Param(f.default, meta["help"], range=meta["range"], choices=meta["choices"])
        assert params[f.name] == expected


def test_the_nodes_declare_the_derived_tables():
    pytest.importorskip("rclpy")
    import ha_perception.node
    import ha_planner.node
    import ha_sim_bridge.node

    assert ha_planner.node.PARAMS is PLANNER_PARAMS
    assert ha_perception.node.PARAMS is PERCEPTION_PARAMS
    from ha_sim_bridge.session import SimBridgeConfig

    assert list(ha_sim_bridge.node.PARAMS) == [f.name for f in fields(SimBridgeConfig)]


def test_the_node_configs_refuse_values_outside_their_choices_and_ranges():
    from ha_msgs_py.errors import UsageError

    with pytest.raises(UsageError, match="^mode must be one of 'service', 'auto', got 'manual'$"):
        PlannerConfig(mode="manual")
    with pytest.raises(UsageError, match=r"^threads must be in \[0, 256\], got 300$"):
        PerceptionConfig(threads=300)


def test_every_stack_config_field_is_one_run_stack_flag_and_demo_shares_the_common_ones():
    from ha_lab.cli.run_stack import COMMON, build_parser
    from ha_lab.cli.stack_config import StackConfig
    from ha_msgs_py.fields import flag_values

    actions = [a for a in build_parser()._actions if a.dest not in ("help", "gif")]
    assert sorted(a.dest for a in actions) == sorted(f.name for f in fields(StackConfig))
    for f in fields(StackConfig):
        (flag,) = [a for a in actions if a.dest == f.name]
        assert flag.help == f.metadata["help"] and flag.default == f.default
    args = build_parser().parse_args(["--objects", "7", "--entities", "dslate", "--in-process"])
    cfg = StackConfig(**flag_values(args, StackConfig))
    assert (cfg.objects, cfg.entities, cfg.in_process, cfg.slots) == (7, "dslate", True, 8)
    demo = {a.dest for a in _subparser("demo")._actions}
    assert set(COMMON) <= demo
    assert {"setting", "preset", "log_dir"}.isdisjoint(demo)  # set per run by ha demo itself


def test_a_stack_config_outside_its_choices_is_refused_in_one_line():
    from ha_lab.cli.stack_config import StackConfig
    from ha_msgs_py.errors import UsageError

    with pytest.raises(UsageError, match="^stack: entities must be one of 'oracle', 'dslate', "
                                         "got 'pixels'$"):
        StackConfig(entities="pixels")
    with pytest.raises(UsageError, match="^stack: episodes must be in"):
        StackConfig(episodes=0)


ENV_CHOICES = (
    "block-rearrange", "block-stack", "tabletop-rearrange", "tabletop-rearrange-continuous")
#: the nodes' parameters as they were written by hand before they were derived (default, range,
#: choices): what `ros2 param` users and launch files rely on
GOLDEN = {
    "planner": {"env": ("block-rearrange", None, ENV_CHOICES), "graph": ("", None, None),
                "entities": ("dslate", None, ("dslate", "oracle")),
                "mode": ("service", None, ("service", "auto")), "seed": (0, (0, 2**31 - 1), None),
                "max_retries": (3, (0, 100), None),
                "avoid_no_ops": (True, None, None),  # added with issue #27 (auto mode's no-ops)
                "preset": ("paper", None, ("paper", "extended")),
                "sample": ("", None, ("", "categorical", "argmax")),
                "edge_action": ("", None, ("", "last", "mean", "factored", "regressed")),
                "fallback": ("", None, ("", "random", "shortest_path", "make_room"))},
    "perception": {"env": ("block-rearrange", None, ENV_CHOICES), "checkpoint": ("", None, None),
                   "num_slots": (0, (0, 64), None), "threads": (1, (0, 256), None),
                   "device": ("auto", None, None), "compile": (False, None, None),
                   "image_size": (64, (0, 4096), None),
                   "overlay_period": (0.0, (0.0, 3600.0), None)},
    "sim_bridge": {"env": ("block-rearrange", None, ENV_CHOICES), "objects": (4, (1, 64), None),
                   "setting": ("complete", None, ("complete", "partial")),
                   "seed": (0, (0, 2**31 - 1), None), "image_size": (64, (4, 4096), None),
                   "horizon_factor": (2.0, (0.01, 1000.0), None),
                   "entities": ("dslate", None, ("dslate", "oracle")),
                   "num_slots": (0, (0, 128), None),
                   "republish_period": (1.0, (0.0, 3600.0), None),
                   "autostart": (True, None, None)},
}


@pytest.mark.parametrize("node", sorted(GOLDEN))
def test_the_derived_parameter_tables_are_the_hand_written_ones(node):
    table = {"planner": lambda: PLANNER_PARAMS, "perception": lambda: PERCEPTION_PARAMS,
             "sim_bridge": lambda: _sim_bridge_params()[0]}[node]()
    got = {name: (p.default, p.range, p.choices) for name, p in table.items()}
    assert got == GOLDEN[node]
    assert all(p.description for p in table.values())
