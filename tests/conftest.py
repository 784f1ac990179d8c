"""Shared test set-up. DDS stays on this host, and each test run gets its own ROS domain.

Both must be set before anything imports rclpy, hence here (pytest loads conftest first).
scripts/test.sh may pass a ROS_DOMAIN_ID; otherwise the process id picks one of 1..101.

The tests mirror the packages (``tests/<package>/``; ``tests/integration/`` for what spans
several); the helpers beside this file (``ros_harness``, ``node_doubles``, ``stack_helpers``) serve
them all.
"""
import os

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 101))
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def ros():
    """An in-process ROS harness: its own Context, executor and probe node, all shut down after the
    test."""
    from ros_harness import RosHarness

    with RosHarness() as harness:
        yield harness


@pytest.fixture(scope="module")
def one_torch_thread():
    """Intra-op threads spin-wait badly on a shared 2-core machine; one thread is much faster.

    Use per module with ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``.
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory):
    """An untrained dSLATE checkpoint of the cpu preset: the nodes' plumbing does not depend on
    its quality (``node_doubles.untrained_checkpoint``)."""
    from node_doubles import untrained_checkpoint

    return untrained_checkpoint(tmp_path_factory.mktemp("ckpt"))
