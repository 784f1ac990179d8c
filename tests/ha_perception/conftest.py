"""Fixtures of the perception tests, each defined once: a tiny generated dataset (the untrained
checkpoint is tests/conftest.py's, shared with the integration tests)."""
import pytest


@pytest.fixture(scope="session")
def dataset(tmp_path_factory):
    """Six 3-frame block-rearrange episodes of 2 objects at 32 px (read only)."""
    from ha_sim_bridge.dataset import generate

    root = tmp_path_factory.mktemp("data") / "block-rearrange-2"
    generate("block-rearrange", root, episodes=6, num_objects=2, episode_length=3, image_size=32,
             progress=False)
    return root

