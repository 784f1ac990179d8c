"""Fixtures shared by tests/ha_lab: one recorded dSLATE episode for the replay and viewer tests."""
import pytest


@pytest.fixture(scope="session")
def dslate_recording(tmp_path_factory):
    """(bag, final status) of one episode of the shipped block-rearrange checkpoint and graph
    (5 objects, seed 0: a task they solve, test_stack.SOLVED_TASKS), recorded in process."""
    import torch

    from ha_lab.cli.stack import run_stack
    from ha_lab.cli.stack_config import StackConfig
    from ha_perception.api import default_checkpoint

    if not default_checkpoint("block-rearrange").is_dir():
        pytest.skip("no shipped block-rearrange checkpoint")
    path = tmp_path_factory.mktemp("replay") / "episode"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as tests/conftest.py's one_torch_thread, for this one run
    try:
        (status,) = run_stack(StackConfig.of(objects=5, seed=0, episodes=1, entities="dslate",
                                             in_process=True, record=str(path)),
                              report=lambda _: None)
    finally:
        torch.set_num_threads(threads)
    assert status.terminated
    return path, status
