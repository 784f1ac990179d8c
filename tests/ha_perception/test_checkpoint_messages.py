"""Checkpoint refusals, each with its exact one-line reason naming the file."""
from __future__ import annotations

import json

import pytest

from ha_perception.checkpoint import (
    FORMAT,
    CheckpointError,
    load_model,
    read_config,
    resolve_weights,
)


def _refusal(fn, *args) -> str:
    with pytest.raises(CheckpointError) as err:
        fn(*args)
    return str(err.value)


def test_config_refusals(tmp_path):
    assert _refusal(read_config,
                    tmp_path) == f"no config.json next to the checkpoint in {tmp_path}"
    (tmp_path / "config.json").write_text(json.dumps({"format": "something/1", "model": {}}))
    assert _refusal(read_config,
                    tmp_path) == f"{tmp_path / 'config.json'} is not a {FORMAT} config"
    (tmp_path / "config.json").write_text(json.dumps({"format": FORMAT}))
    assert _refusal(read_config, tmp_path) == f"{tmp_path / 'config.json'} has no 'model' section"


def test_weights_refusals(tmp_path):
    assert _refusal(resolve_weights,
                    tmp_path) == f"{tmp_path} holds neither model.pt nor checkpoint.pt"
    missing = tmp_path / "gone.pt"
    assert _refusal(resolve_weights, missing) == f"checkpoint {missing} does not exist"
    weights = tmp_path / "w.pt"
    weights.write_bytes(b"x")
    assert resolve_weights(weights) == weights


def test_a_mismatch_names_the_first_lines_of_the_difference(tmp_path):
    from ha_perception.checkpoint import atomic_save
    from ha_perception.config import config_to_dict, named_config
    from ha_perception.model import build_model

    cfg, _ = named_config("cpu")
    (tmp_path / "config.json").write_text(json.dumps({"format": FORMAT,
                                                      "model": config_to_dict(cfg)}))
    state = build_model(cfg).state_dict()
    state["extra.weight"] = state[next(iter(state))]
    atomic_save({"model": state}, tmp_path / "model.pt")
    message = _refusal(load_model, tmp_path)
    assert message.startswith(f"{tmp_path / 'model.pt'} does not match its config: Error(s) in "
                              f"loading state_dict")
    assert "Unexpected key(s) in state_dict: \"extra.weight\"" in message
    # the first two lines, joined by a space
    assert "\n" not in message and "state_dict for SpatialSlots: " in message
