"""The planner tests' shared fixtures, each defined once: the graphs they plan on and a task."""
import pytest

from stack_helpers import synthetic_grid_graph


@pytest.fixture(scope="module")
def grid_graph():
    """Alg. 1 on random moves in the synthetic 4x4 grid (built once per test process)."""
    return synthetic_grid_graph()
