"""Every numeric flag declares its range (issue 40, item 6): derived from a config field
(``described(range=)``) or hand-written (``bounded_int`` / ``bounded_float``), so that a value
outside it is one line and exit status 2, never a traceback or a run of nonsense."""
import argparse

import numpy as np
import pytest

from ha_lab import cli
from ha_msgs_py.errors import UsageError

from cli_helpers import refused as _refused


def _parsers():
    """(prog, parser) of every ``ha`` command and action, run_stack.py and submit_goal."""
    from ha_lab.cli.run_stack import build_parser as run_stack_parser
    from ha_sim_bridge.submit_goal import build_parser as submit_goal_parser

    todo = [cli.build_parser(), run_stack_parser(), submit_goal_parser()]
    while todo:
        parser = todo.pop()
        yield parser.prog, parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                todo.extend(action.choices.values())


def _numeric(action) -> bool:
    return action.type is not None and action.type.__name__ in ("int", "float")


def test_every_numeric_flag_of_every_command_declares_its_range():
    flags = [(prog, action) for prog, parser in _parsers() for action in parser._actions
             if _numeric(action)]
    assert len(flags) > 90  # ha train, eval, graph build, baseline train: every field
    missing = [f"{prog} {action.option_strings[0]}" for prog, action in flags
               if getattr(action.type, "range", None) is None]
    assert missing == []
    untyped = [f"{prog} {action.option_strings[0]}" for prog, parser in _parsers()
               for action in parser._actions if action.type in (int, float)]
    assert untyped == []  # a bare int / float: no range, a NaN let through


#: the other arguments each command needs to get as far as the flag
NEEDS = {"train": "--env block-rearrange --data d --out o",
         "baseline train": "--method iql --data d --out o --steps 1",
         "perceive": "--env block-rearrange --image i.png --out o.png",
         "replay": "b", "graph show": "g --out o", "bag play": "b"}
#: ``ha COMMAND FLAG VALUE``: what argparse says after "argument FLAG: " (the issue's numbers)
REFUSED = """
train --lr -1 | lr must be in [0.0, 1.0], got -1.0
train --grad-clip -1 | grad_clip must be in [0.0, inf], got -1.0
train --seed -1 | seed must be in [0, 4294967295], got -1
train --threads 0 | threads must be in [1, 1024], got 0
baseline train --weight-temp -10 | weight_temp must be in [0.0, inf], got -10.0
baseline train --seed -1 | seed must be in [0, 4294967295], got -1
baseline train --save-every 0 | must be in [1, 1000000000000], got 0
perceive --iterations 0 | must be in [1, 100], got 0
perceive --scale 0 | must be in [1, 64], got 0
perceive --scale 100000 | must be in [1, 64], got 100000
replay --tolerance nan | must be a finite number, got 'nan'
replay --tolerance -1 | must be in [0.0, inf), got -1
replay --timeout nan | must be a finite number, got 'nan'
replay --timeout 0 | must be in (0.0, 86400.0], got 0
graph show --perplexity 0 | must be in (0.0, 10000.0], got 0
bag play --rate 0 | must be in (0.0, 1000.0], got 0
""".strip().splitlines()


@pytest.mark.parametrize("case", REFUSED)
def test_the_issues_numbers_are_refused_in_one_line(capsys, tmp_path, monkeypatch, case):
    given, says = case.split(" | ")
    *command, flag, value = given.split()
    command = " ".join(command)
    monkeypatch.chdir(tmp_path)
    argv = [*command.split(), *NEEDS[command].split(), flag, value]
    name = "-r/--rate" if flag == "--rate" else flag
    assert _refused(capsys, *argv) == (2, f"ha {command}: error: argument {name}: {says}")
    assert list(tmp_path.iterdir()) == []  # nothing written


@pytest.mark.parametrize("field, value, says", [
    ("lr", 0.0, "lr must be > 0, got 0.0"),
    ("grad_clip", 0.0, "grad_clip must be > 0, got 0.0"),
    ("identity_temperature", 0.0, "identity_temperature must be > 0, got 0.0"),
    ("pred_weight", -1.0, "pred_weight must be in [0.0, inf], got -1.0"),
    ("eval_episodes", 0, "eval_episodes must be in [1, 1000000000], got 0"),
])
def test_the_training_config_holds_its_ranges_too(field, value, says):
    from ha_perception.training.config import TrainConfig

    with pytest.raises(UsageError) as err:
        TrainConfig(**{field: value})
    assert str(err.value) == says


def test_offline_rl_and_stack_configs_hold_their_open_ends():
    from ha_lab.baselines.offline_rl import OfflineRLConfig
    from ha_lab.cli.stack_config import StackConfig

    with pytest.raises(UsageError, match="max_weight must be positive"):
        OfflineRLConfig(max_weight=0.0)
    with pytest.raises(UsageError, match=r"^stack: episode_timeout must be > 0, got 0.0$"):
        StackConfig.of(episode_timeout=0.0)
    from ha_lab.eval.config import EvalConfig

    with pytest.raises(UsageError, match=r"^objects must be in \[1, 64\], got 0$"):
        EvalConfig(objects=(4, 0))


def test_perceive_refuses_an_output_too_large_before_it_encodes(capsys, tmp_path):
    import imageio.v3 as iio

    from ha_perception.api import default_checkpoint

    if not default_checkpoint("block-rearrange").is_dir():
        pytest.skip("no shipped block-rearrange checkpoint")
    iio.imwrite(tmp_path / "in.png", np.zeros((512, 512, 3), np.uint8))
    code, line = _refused(capsys, "perceive", "--env", "block-rearrange", "--image",
                          tmp_path / "in.png", "--out", tmp_path / "out.png", "--scale", "64")
    assert code == 2 and line.startswith("ha perceive: error: the output would be 32768 x ")
    assert line.endswith("pixels, more than 67108864; use a smaller --scale")
    assert not (tmp_path / "out.png").exists()
    code, _ = _refused(capsys, "perceive", "--env", "block-rearrange", "--image",
                       tmp_path / "in.png", "--out", tmp_path / "out.png", "--scale", "1",
                       "--iterations", "1")
    assert code == 0 and iio.imread(tmp_path / "out.png").shape[0] == 512


def test_the_perception_api_refuses_zero_iterations():
    from ha_perception.api import Perception, PerceptionInputError
    from ha_perception.model import build_model

    from tiny_models import TINY

    perception = Perception(build_model(TINY).eval())
    with pytest.raises(PerceptionInputError, match="^iterations must be >= 1, got 0$"):
        perception.encode(np.zeros((1, 16, 16, 3), np.uint8), iterations=0)
