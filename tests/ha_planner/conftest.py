"""The planner tests' shared fixtures, each defined once: the graphs they plan on, a task, and
planner nodes whose callbacks a test calls itself."""
import pytest

from stack_helpers import oracle_graph, stack_videos, synthetic_grid_graph


@pytest.fixture(scope="module")
def grid_graph():
    """Alg. 1 on random moves in the synthetic 4x4 grid (built once per test process)."""
    return synthetic_grid_graph()


@pytest.fixture(scope="module")
def stack_world():
    """(world, graph): Alg. 1 on two blocks stacking in three columns of a synthetic grid."""
    from ha_planner.build import build_graph_from_arrays
    from ha_planner.graph_meta import GraphConfig

    w, ent, actions = stack_videos()
    return w, build_graph_from_arrays(ent, actions, GraphConfig(num_clusters=10),
                                      slot_is_object=True)


@pytest.fixture(scope="module")
def oracle_dir():
    """The directory of the block-rearrange oracle graph (``stack_helpers.oracle_graph``)."""
    return oracle_graph()


@pytest.fixture(scope="module")
def graph(oracle_dir):
    """The block-rearrange oracle graph, loaded."""
    from ha_planner.graph_files import load_graph

    return load_graph(oracle_dir)


@pytest.fixture(scope="module")
def task():
    """The info of a block-rearrange task of 5 cubes (reset seed 3)."""
    from ha_sim_bridge.envs import make_env

    env = make_env("block-rearrange", num_objects=5)
    _, info = env.reset(seed=3)
    env.close()
    return info


@pytest.fixture
def log(monkeypatch):
    """Every log line of the planner nodes made in the test (``node_doubles.Log``)."""
    from ha_planner.node import PlannerNode

    from node_doubles import record_logs

    return record_logs(monkeypatch, PlannerNode)


@pytest.fixture
def make(log):
    """make(graph, **params) -> a planner node in its own Context, its action publisher a
    ``node_doubles.Sent``; all destroyed after the test."""
    from rclpy.parameter import Parameter

    from ha_planner.node import PlannerNode

    from node_doubles import Sent, node_context

    with node_context() as (context, nodes):
        def make(graph, **params):
            overrides = ([Parameter("graph", value=str(graph))]
                         + [Parameter(k, value=v) for k, v in params.items()])
            node = PlannerNode(context=context, parameter_overrides=overrides)
            node.action_publisher = Sent()
            nodes.append(node)
            return node

        yield make
