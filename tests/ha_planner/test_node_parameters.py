"""What a parameter change rebuilds, and when it takes effect, in the planner node (in process)."""
import pytest
from rclpy.parameter import Parameter

from ha_planner.node import PlannerNode

pytestmark = pytest.mark.timeout(120)


def test_mode_and_max_retries_keep_the_policy_and_control_changes_rebuild_it(ros, oracle_dir):
    overrides = [Parameter("graph", value=str(oracle_dir)),
                 Parameter("env", value="block-rearrange")]
    node = ros.add(PlannerNode(context=ros.context, parameter_overrides=overrides))
    policy = node.session.policy
    for name, value in (("mode", "auto"), ("max_retries", 5), ("mode", "service")):
        assert node.set_parameters([Parameter(name, value=value)])[0].successful is True
        assert node.session.policy is policy, name  # neither changes the graph or Alg. 2's choices
        ros.wait_for(lambda: not node.rechecking,
                     what="the one-shot re-check after a parameter change")
    assert node.get_parameter("max_retries").value == 5
    assert node.set_parameters([Parameter("sample", value="argmax")])[0].successful is True
    assert node.session.policy is not policy and node.session.policy.config.sample == "argmax"
    both = node.set_parameters_atomically([Parameter("mode", value="auto"),
                                           Parameter("sample", value="")])
    # rebuilt: one is not mode
    assert both.successful is True and node.session.policy.config.sample == "categorical"
    ros.wait_for(lambda: not node.rechecking, what="the one-shot re-check")
