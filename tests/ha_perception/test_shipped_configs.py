"""The shipped checkpoints' config.json against the training command of their COMMAND.md: the
preset it names, for its env, gives the model section (inference settings included), so that a
retrain with the documented command rebuilds it."""
import argparse
import shlex

import pytest

from ha_msgs_py.fields import flag_values
from ha_perception import checkpoint as ckpt
from ha_perception.api import default_checkpoint
from ha_perception.cli.train import register
from ha_perception.config import config_to_dict, model_config_from_dict
from ha_perception.training.config import TrainConfig
from ha_perception.training.train import build_configs

SHIPPED = ("block-rearrange", "block-stack", "tabletop-rearrange", "tabletop-rearrange-continuous")
#: what training measures on its data rather than takes from the preset
MEASURED = {"spatial": ("object_mass",)}


def _documented_command(directory) -> argparse.Namespace:
    """The ``ha train`` line of COMMAND.md, parsed by ``ha train``'s own parser."""
    lines = [line for line in (directory / "COMMAND.md").read_text().splitlines()
             if line.startswith(".venv/bin/ha train ")]
    assert len(lines) == 1, lines
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    return parser.parse_args(shlex.split(lines[0])[1:])


def _unmeasured(cfg) -> dict:
    data = config_to_dict(cfg)
    for section, names in MEASURED.items():
        for name in names:
            data[section].pop(name)
    return data


@pytest.mark.parametrize("env", SHIPPED)
def test_the_documented_command_gives_the_shipped_model_config(env):
    directory = default_checkpoint(env)
    meta = ckpt.read_config(directory)
    shipped = model_config_from_dict(meta["model"], ckpt.FORMATS[meta["format"]])
    args = _documented_command(directory)
    preset, _ = build_configs(args.config, args.env, flag_values(args, TrainConfig),
                              args.model_overrides)
    assert _unmeasured(preset) == _unmeasured(shipped)


def test_the_inference_settings_differ_where_the_checkpoints_chose_them():
    """The test above would pass on presets that ignore the env: the shipped settings differ."""
    settings = {}
    for env in SHIPPED:
        meta = ckpt.read_config(default_checkpoint(env))
        cfg = model_config_from_dict(meta["model"], ckpt.FORMATS[meta["format"]])
        settings[env] = (cfg.infer_iterations, cfg.spatial.infer_appearance,
                         cfg.spatial.infer_reseed)
    assert settings == {"block-rearrange": (7, 1.0, False), "block-stack": (7, 1.0, True),
                        "tabletop-rearrange": (4, 0.0, False),
                        "tabletop-rearrange-continuous": (4, 0.0, False)}
