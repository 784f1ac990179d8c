"""The planner's one-shot re-check timer after a parameter change is destroyed once it has
fired."""
import pytest
from rclpy.parameter import Parameter

from ha_planner.node import PlannerNode

from ros_harness import RosHarness
from stack_helpers import oracle_graph

pytestmark = pytest.mark.timeout(120)


def test_the_parameter_kick_timer_fires_once_and_is_removed():
    with RosHarness() as ros:
        overrides = [Parameter("graph", value=str(oracle_graph())),
                     Parameter("env", value="block-rearrange")]
        node = ros.add(PlannerNode(context=ros.context, parameter_overrides=overrides))
        before = len(list(node.timers))
        assert node.set_parameters([Parameter("max_retries", value=4)])[0].successful is True
        assert node.rechecking and len(list(node.timers)) == before + 1
        ros.wait_for(lambda: not node.rechecking, what="the re-check")
        assert len(list(node.timers)) == before  # destroyed, not left to fire every millisecond
