"""Each node's defaults as a ``--params-file`` (``config/<node>.yaml``, installed in its share dir)
and its ``--help``, both derived from the node's config dataclass (issue #27)."""
import dataclasses
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context

from ha_msgs_py.node_main import params_yaml

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.timeout(120), pytest.mark.usefixtures("one_torch_thread")]


def _nodes():
    from ha_lab.recorder import RecorderConfig, RecorderNode
    from ha_lab.recorder import main as recorder_main
    from ha_perception.node import PerceptionNode
    from ha_perception.node import main as perception_main
    from ha_perception.node_params import PerceptionConfig
    from ha_planner.node import PlannerNode
    from ha_planner.node import main as planner_main
    from ha_planner.node_params import PlannerConfig
    from ha_sim_bridge.node import SimBridgeNode
    from ha_sim_bridge.node import main as sim_main
    from ha_sim_bridge.node_params import SimBridgeConfig

    return {"ha_lab": ("recorder", RecorderConfig, RecorderNode, recorder_main),
            "ha_sim_bridge": ("sim_bridge", SimBridgeConfig, SimBridgeNode, sim_main),
            "ha_perception": ("perception", PerceptionConfig, PerceptionNode, perception_main),
            "ha_planner": ("planner", PlannerConfig, PlannerNode, planner_main)}


@pytest.mark.parametrize("package", ["ha_sim_bridge", "ha_perception", "ha_planner", "ha_lab"])
def test_the_committed_params_file_holds_the_config_defaults_and_is_installed(package):
    node, config, _, _ = _nodes()[package]
    path = ROOT / "src" / package / "config" / f"{node}.yaml"
    assert path.read_text() == params_yaml(config, node), (
        f"{path} is stale: write ha_msgs_py.node_main.params_yaml({config.__name__}, {node!r}) "
        "into it")
    setup = (ROOT / "src" / package / "setup.py").read_text()
    assert f'("share/" + package_name + "/config", ["config/{node}.yaml"])' in setup


@pytest.mark.parametrize("package, name, value", [
    ("ha_sim_bridge", "objects", 3), ("ha_perception", "num_slots", 5), ("ha_planner", "seed", 7)])
def test_the_params_file_loads_in_any_namespace_and_an_edited_copy_wins(package, name, value,
                                                                       tmp_path):
    node, config, node_class, _ = _nodes()[package]
    committed = ROOT / "src" / package / "config" / f"{node}.yaml"
    defaults = {f.name: f.default for f in dataclasses.fields(config)}
    edited = tmp_path / f"{node}.yaml"
    line = f"    {name}: {defaults[name]}\n"
    assert line in committed.read_text()
    edited.write_text(committed.read_text().replace(line, f"    {name}: {value}\n"))
    for path, want, ns in ((committed, defaults, []), (edited, defaults | {name: value}, []),
                           (edited, defaults | {name: value}, ["-r", "__ns:=/cell1"])):
        context = Context()
        rclpy.init(context=context, args=["--ros-args", *ns, "--params-file", str(path)])
        made = None
        try:
            made = node_class(context=context)
            assert {k: made.get_parameter(k).value for k in defaults} == want, path
        finally:
            if made is not None:
                made.destroy_node()
            rclpy.shutdown(context=context)


@pytest.mark.parametrize("package", ["ha_sim_bridge", "ha_perception", "ha_planner", "ha_lab"])
def test_help_lists_every_parameter_and_starts_nothing(package, capsys, monkeypatch):
    node, config, node_class, main = _nodes()[package]
    monkeypatch.setattr(rclpy, "init", lambda *a, **k: pytest.fail("--help started ROS"))
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    executable = {"ha_lab": "record"}.get(package, node)  # as in the package's setup.py
    assert f"'{executable} = {package}." in (ROOT / "src" / package / "setup.py").read_text()
    assert out.startswith(f"usage: ros2 run {package} {executable} [--help] [--ros-args ")
    for f in dataclasses.fields(config):
        assert f"\n  {f.name} ({type(f.default).__name__}, default " in out, f.name
        assert f.metadata["help"] in out
    assert f"share/{package}/config/{node}.yaml" in out
    assert main(["-h", "--ros-args", "-p", "seed:=1"]) == 0  # ROS arguments after it: still help
