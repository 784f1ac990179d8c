"""One-line refusals that name the file and the fault: dataset arrays and checkpoint payloads."""
import numpy as np
import pytest
import torch

from ha_perception.checkpoint import CheckpointError, load_payload
from ha_sim_bridge.dataset import DatasetError, check_array

META = {"episode_length": 2, "num_objects": 2, "image_size": 16}


def test_a_single_non_finite_value_is_located_by_its_episode(tmp_path):
    actions = np.zeros((3, 1, 6), np.float32)
    actions[1, 0, 4] = np.inf
    with pytest.raises(DatasetError,
                       match=r"'actions' holds non-finite values \(first at episode 1 of the "
                             r"shard\)$"):
        check_array(tmp_path / "shard-00000.h5", "actions", actions, META, 3)
    actions[2, 0, 0] = np.nan  # the first one is still episode 1
    with pytest.raises(DatasetError, match=r"first at episode 1 of the shard\)$"):
        check_array(tmp_path / "shard-00000.h5", "actions", actions, META, 3)


def test_checkpoint_payload_refusals_name_the_file(tmp_path):
    missing = tmp_path / "none.pt"
    with pytest.raises(CheckpointError, match=f"^checkpoint {missing} does not exist$"):
        load_payload(missing)
    listed = tmp_path / "list.pt"
    torch.save([torch.zeros(2)], listed)
    with pytest.raises(CheckpointError, match=f"^checkpoint {listed} does not hold a state dict$"):
        load_payload(listed)
    good = tmp_path / "good.pt"
    torch.save({"w": torch.ones(2)}, good)
    assert torch.equal(load_payload(good)["w"], torch.ones(2))
