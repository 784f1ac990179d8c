"""rclpy's own parameters on every node, through the real parameter services: ``use_sim_time``
false is a no-op and true is refused in one line (``ha_msgs_py.params``), a parameter a node does
not own is refused, and ``ros2 param dump`` then ``ros2 param load`` (list, get, then set every
parameter) round-trips with the node left running and its values unchanged."""
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
from rclpy.parameter import Parameter

from ha_msgs_py.errors import UsageError
from ha_msgs_py.params import SIM_TIME_REFUSED

from stack_helpers import oracle_graph

pytestmark = pytest.mark.timeout(180)


def _node(name: str, ros, checkpoint, extra=()):
    overrides = list(extra)
    if name == "sim_bridge":
        from ha_sim_bridge.node import SimBridgeNode as cls
    elif name == "planner":
        from ha_planner.node import PlannerNode as cls

        overrides += [Parameter("graph", value=str(oracle_graph())),
                      Parameter("entities", value="oracle")]
    else:
        from ha_perception.node import PerceptionNode as cls

        overrides += [Parameter("checkpoint", value=str(checkpoint))]
    return ros.add(cls(context=ros.context, parameter_overrides=overrides))


def _set(ros, node, params: list[ParameterMsg]):
    request = SetParameters.Request(parameters=params)
    return ros.call(SetParameters, f"/{node.get_name()}/set_parameters", request).results


NODES = ("sim_bridge", "planner", "perception")


@pytest.mark.parametrize("name", NODES)
def test_use_sim_time_false_is_a_no_op_and_true_is_refused_in_one_line(ros, checkpoint, name):
    node = _node(name, ros, checkpoint)
    off = Parameter("use_sim_time", value=False).to_parameter_msg()
    on = Parameter("use_sim_time", value=True).to_parameter_msg()
    (ok,) = _set(ros, node, [off])
    assert ok.successful
    (refused,) = _set(ros, node, [on])
    assert not refused.successful and refused.reason == SIM_TIME_REFUSED
    assert node.get_parameter("use_sim_time").value is False
    # a parameter the node does not own (rclpy declares none for it)
    (unknown,) = _set(ros, node, [Parameter("objets", value=7).to_parameter_msg()])
    assert not unknown.successful
    assert node.context.ok()


@pytest.mark.parametrize("name", NODES)
def test_a_node_started_with_use_sim_time_true_is_refused(ros, checkpoint, name):
    with pytest.raises(UsageError) as err:
        _node(name, ros, checkpoint, [Parameter("use_sim_time", value=True)])
    assert str(err.value) == SIM_TIME_REFUSED


@pytest.mark.parametrize("name", [*NODES, "recorder"])
def test_a_node_that_refuses_to_start_destroys_itself_before_it_raises(ros, checkpoint, name,
                                                                        monkeypatch, tmp_path):
    """Found in a loaded full-suite run (issue 40): the half-built node of the test above was
    left to the garbage collector, which finalised it inside a later test's node creation, after
    its context had shut down; rcl's node teardown then spun in Fast DDS for ever (py-spy and
    gdb: rcl_node_fini -> destroy_participant -> DomainParticipant::set_listener)."""
    from rclpy.node import Node

    destroyed = []
    real = Node.destroy_node
    monkeypatch.setattr(Node, "destroy_node", lambda self: (destroyed.append(self), real(self)))
    sim_time = [Parameter("use_sim_time", value=True)]
    with pytest.raises(UsageError):
        if name == "recorder":
            from ha_lab.recorder import RecorderNode

            RecorderNode(context=ros.context, parameter_overrides=[
                Parameter("bag", value=str(tmp_path / "bag")), *sim_time])
        else:
            _node(name, ros, checkpoint, sim_time)
    kinds = {"sim_bridge": "SimBridgeNode", "planner": "PlannerNode",
             "perception": "PerceptionNode", "recorder": "RecorderNode"}
    assert [type(node).__name__ for node in destroyed] == [kinds[name]]
    assert not (tmp_path / "bag").exists()


@pytest.mark.parametrize("name", NODES)
def test_dump_then_load_round_trips(ros, checkpoint, name):
    node = _node(name, ros, checkpoint)
    prefix = f"/{node.get_name()}"
    names = ros.call(ListParameters, f"{prefix}/list_parameters").result.names
    values = ros.call(GetParameters, f"{prefix}/get_parameters",
                      GetParameters.Request(names=names)).values
    dumped = [ParameterMsg(name=n, value=v) for n, v in zip(names, values, strict=True)]
    results = _set(ros, node, dumped)  # what `ros2 param load` of the dump sends
    refused = {p.name: r.reason for p, r in zip(dumped, results, strict=True) if not r.successful}
    # only rclpy's read-only parameter, which no load may set
    assert set(refused) <= {"start_type_description_service"}, refused
    after = ros.call(GetParameters, f"{prefix}/get_parameters",
                     GetParameters.Request(names=names)).values
    assert after == values and node.context.ok()
