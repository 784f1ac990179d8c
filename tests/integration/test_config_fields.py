"""Each config field is declared once: every field of TrainConfig, EvalConfig, MethodSpec,
GraphConfig, OfflineRLConfig, ExecutorConfig and the three node configs reaches exactly one
``ha`` flag or ROS parameter, derived from the dataclass."""
import argparse
import json
from dataclasses import asdict, fields
from pathlib import Path

import pytest

from ha_lab.baselines.offline_rl import OfflineRLConfig
from ha_lab.cli import build_parser
from ha_lab.eval.config import EvalConfig
from ha_lab.eval.methods import MethodSpec
from ha_lab.executors import ExecutorConfig
from ha_msgs_py.fields import flag_name, flag_values
from ha_msgs_py.params import Param
from ha_perception.node_params import PARAMS as PERCEPTION_PARAMS
from ha_perception.node_params import PerceptionConfig
from ha_perception.training.config import TrainConfig
from ha_planner.graph_meta import GraphConfig
from ha_planner.node_params import PARAMS as PLANNER_PARAMS
from ha_planner.node_params import PlannerConfig

ROOT = Path(__file__).resolve().parents[2]


def _subparser(*names: str) -> argparse.ArgumentParser:
    parser = build_parser()
    for name in names:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    return parser


@pytest.mark.parametrize("command, cls, not_flags", [
    (("train",), TrainConfig, ()), (("eval",), EvalConfig, ()),
    (("eval",), MethodSpec, ("name", "options")), (("graph", "build"), GraphConfig, ()),
    (("baseline", "train"), OfflineRLConfig, ("method",)), (("sweep",), EvalConfig, ()),
    (("sweep",), MethodSpec, ("name", "options")),
    *[(command, ExecutorConfig, ()) for command in (("eval",), ("sweep",), ("data", "generate"),
                                                     ("graph", "build"))]])
def test_every_config_field_is_exactly_one_flag_of_its_command(command, cls, not_flags):
    actions = [a for a in _subparser(*command)._actions if a.dest != "help"]
    for f in fields(cls):
        if f.name in not_flags:
            continue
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


#: the shipped graphs, in the package and (in a checkout) under results/
SHIPPED_GRAPHS = sorted(p.parent for p in (ROOT / "src").rglob("data/graphs/*/graph.json"))
SHIPPED_GRAPHS += sorted({p.parent for p in (ROOT / "results").rglob("graph.json")})


def test_graph_build_flags_rebuild_the_config_of_every_shipped_graph():
    """``ha graph build`` with the flags of a shipped graph's recorded config builds that config
    (its other fields are the env's Table 6/7 or the defaults); the old names --clusters and
    --support still work. The graphs themselves save back byte for byte
    (tests/ha_planner/test_graph_meta.py). A None no flag sets (point_quantile, recorded as None
    by graphs built before it existed) is left out of the comparison."""
    from dataclasses import replace

    from ha_planner.graph_files import load_graph

    assert len(SHIPPED_GRAPHS) >= 8
    old_names = {"num_clusters": "--clusters", "precondition_support": "--support"}
    for path in SHIPPED_GRAPHS:
        graph = load_graph(path)
        env, recorded = graph.meta.env, graph.meta.config
        argv = ["--env", env, "--data", "d", "--out", "o"]
        for name, value in asdict(recorded).items():
            if value is not None:
                argv += [old_names.get(name, flag_name(name)), str(value)]
        args = _subparser("graph", "build").parse_args(argv)
        built = GraphConfig.for_env(env, **flag_values(args, GraphConfig))
        unset = {k: None for k, v in asdict(recorded).items() if v is None}
        assert replace(built, **unset) == recorded, path
    args = _subparser("graph", "build").parse_args(["--env", "block-stack", "--data", "d",
                                                    "--out", "o"])
    assert GraphConfig.for_env("block-stack", **flag_values(args, GraphConfig)) == (
        GraphConfig(num_clusters=47))  # no flags: Table 7's clusters, the defaults


def test_baseline_train_flags_build_the_config_and_every_shipped_baseline_config_loads():
    parse = _subparser("baseline", "train").parse_args
    base = ["--method", "iql", "--data", "d", "--out", "o", "--steps", "3"]
    given = OfflineRLConfig(method="iql", **flag_values(parse(base), OfflineRLConfig,
                                                         skip=("method",)))
    assert given == OfflineRLConfig(method="iql")  # the defaults are the config's
    args = parse([*base, "--lr", "0.001", "--expectile", "0.7"])  # --lr: the old name
    assert (args.learning_rate, args.expectile) == (0.001, 0.7)
    shipped = sorted((ROOT / "src" / "ha_lab").rglob("data/baselines/*/*/config.json"))
    assert len(shipped) >= 8
    for path in shipped:
        config = json.loads(path.read_text())["config"]
        assert asdict(OfflineRLConfig(**config)) == config, path


def _sim_bridge_params():
    pytest.importorskip("rclpy")
    from ha_sim_bridge.node import PARAMS
    from ha_sim_bridge.node_params import SimBridgeConfig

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
    from ha_sim_bridge.node_params import SimBridgeConfig

    assert list(ha_sim_bridge.node.PARAMS) == [f.name for f in fields(SimBridgeConfig)]


def test_the_node_configs_refuse_values_outside_their_choices_and_ranges():
    from ha_msgs_py.errors import UsageError

    with pytest.raises(UsageError, match="^mode must be one of 'service', 'auto', got 'manual'$"):
        PlannerConfig(mode="manual")
    with pytest.raises(UsageError, match=r"^threads must be in \[0, 256\], got 300$"):
        PerceptionConfig(threads=300)


def test_run_stack_flags_are_the_stack_nodes_fields_and_its_own_and_demo_shares_some():
    """Each node setting of the stack is one flag, derived from the field of its first node
    (help, default: the stack's), and sets that field in each of its nodes."""
    from ha_lab.cli.run_stack import COMMON, build_parser
    from ha_lab.cli.stack_config import NODE_FLAGS, PARTS, StackConfig, stack_flag_values

    actions = [a for a in build_parser()._actions if a.dest not in ("help", "gif")]
    own = [f for f in fields(StackConfig) if f.name not in PARTS]
    assert sorted(a.dest for a in actions) == sorted([*NODE_FLAGS, *(f.name for f in own)])
    default = StackConfig()
    for name, (part, *_) in NODE_FLAGS.items():
        (flag,) = [a for a in actions if a.dest == name]
        node = getattr(default, part)
        (declared,) = [f for f in fields(node) if f.name == name]
        assert flag.help == declared.metadata["help"] and flag.default == getattr(node, name)
    for f in own:
        (flag,) = [a for a in actions if a.dest == f.name]
        assert flag.help == f.metadata["help"] and flag.default == f.default
    args = build_parser().parse_args(["--objects", "7", "--entities", "dslate", "--in-process",
                                      "--env", "block-stack", "--seed", "3"])
    cfg = StackConfig.of(**stack_flag_values(args))
    assert (cfg.objects, cfg.entities, cfg.in_process, cfg.slots) == (7, "dslate", True, 8)
    assert {cfg.sim_bridge.env, cfg.perception.env, cfg.planner.env} == {"block-stack"}
    assert (cfg.sim_bridge.seed, cfg.planner.seed, cfg.planner.entities) == (3, 3, "dslate")
    demo = {a.dest for a in _subparser("demo")._actions}
    assert set(COMMON) <= demo
    assert {"setting", "preset", "log_dir"}.isdisjoint(demo)  # set per run by ha demo itself


def test_a_stack_config_outside_its_choices_or_of_nodes_that_disagree_is_refused_in_one_line():
    from ha_lab.cli.stack_config import StackConfig
    from ha_msgs_py.errors import UsageError
    from ha_planner.node_params import PlannerConfig

    with pytest.raises(UsageError, match="^stack: entities must be one of 'oracle', 'dslate', "
                                         "got 'pixels'$"):
        StackConfig.of(entities="pixels")
    with pytest.raises(UsageError, match="^stack: episodes must be in"):
        StackConfig.of(episodes=0)
    with pytest.raises(UsageError, match="^stack: the nodes' env differ: {'sim_bridge': "
                                         "'block-rearrange', 'perception': 'block-rearrange', "
                                         "'planner': 'block-stack'}$"):
        StackConfig(planner=PlannerConfig(env="block-stack", entities="oracle"))


ENV_CHOICES = (
    "block-rearrange", "block-stack", "tabletop-rearrange", "tabletop-rearrange-continuous")
#: the nodes' parameters as they were written by hand before they were derived (default, range,
#: choices): what `ros2 param` users and launch files rely on. Issue 37: `image_size` 0 (the new
#: default) is the env's own, -1 perception's "any square image"; entities list oracle first.
SOURCES = ("oracle", "dslate")
GOLDEN = {
    "planner": {"env": ("block-rearrange", None, ENV_CHOICES), "graph": ("", None, None),
                "entities": ("dslate", None, SOURCES),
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
                   "image_size": (0, (-1, 4096), None),
                   "overlay_period": (0.0, (0.0, 3600.0), None),
                   "annotations": (True, None, None)},
    "sim_bridge": {"env": ("block-rearrange", None, ENV_CHOICES), "objects": (4, (1, 64), None),
                   "setting": ("complete", None, ("complete", "partial")),
                   "seed": (0, (0, 2**31 - 1), None), "image_size": (0, (0, 4096), None),
                   "horizon_factor": (2.0, (0.01, 1000.0), None),
                   "entities": ("dslate", None, SOURCES),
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
