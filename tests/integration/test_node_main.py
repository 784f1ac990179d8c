"""Each node's ``main()`` (what ``ros2 run`` calls) ends with one line and status 2 on a bad
parameter.

These run in process on rclpy's default context, which ``run_node`` initialises and shuts down.
"""
import pytest

from ha_perception.node import main as perception_main
from ha_planner.node import main as planner_main
from ha_sim_bridge.node import main as sim_bridge_main

pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize("main, name, bad", [
    (sim_bridge_main, "sim_bridge", "objects:=0"),
    (perception_main, "perception", "threads:=-1"),
    (planner_main, "planner", "mode:=sometimes"),
])
def test_main_refuses_a_bad_start_up_parameter_in_one_line(main, name, bad, capsys):
    assert main(["--ros-args", "-p", bad, "-r", f"__node:={name}_main_test"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert (len(err) == 1 and err[0].startswith(f"{name}: error: ")
            and bad.split(":=")[0] in err[0]), err
