"""The sim bridge publishes each episode status on /diagnostics too, for diagnostic tools."""
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import msg_to_status
from ha_sim_bridge.node import SimBridgeNode

pytestmark = pytest.mark.timeout(120)


def test_every_status_also_goes_to_diagnostics(ros):
    diagnostics = ros.listen(DiagnosticArray, "/diagnostics", qos.DEFAULT)
    status = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
    sim = ros.add(SimBridgeNode(context=ros.context, parameter_overrides=[
        Parameter("objects", value=3), Parameter("autostart", value=False)]))
    ros.wait_for(lambda: sim.count_subscribers(topics.DIAGNOSTICS) > 0, what="matching")
    answer = ros.call(Trigger, topics.RESET_SERVICE)
    assert answer.success
    ros.wait_for(lambda: diagnostics.msgs and status.msgs, what="a status on both topics")
    assert diagnostics.msgs[-1] == status.msgs[-1]
    got = msg_to_status(diagnostics.msgs[-1])
    assert (got.episode, got.step, got.num_constraints) == (0, 0, 3)
    assert diagnostics.msgs[-1].status[0].level == DiagnosticStatus.OK  # while it runs
