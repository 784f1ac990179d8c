"""Strict options and finite numbers (issue 28): every bad value is one line, exit status 2, and
nothing is left behind; no bare NaN is ever written to JSON."""
import json
import math

import pytest

from ha_lab import cli
from ha_lab.cli.eval import parse_option
from ha_msgs_py.errors import UsageError
from ha_msgs_py.files import json_text, write_json

from cli_helpers import refused as _refused

_EVAL = ("eval", "--env", "block-rearrange", "--method", "rand", "--episodes", 1, "--seeds", 1,
         "--objects", 2, "--workers", 1)


@pytest.mark.parametrize("args, says", [
    (("--action-noise", "nan"), "argument --action-noise: must be a finite number, got 'nan'"),
    (("--horizon-factor", "inf"), "argument --horizon-factor: must be a finite number, got 'inf'"),
    (("--image-size", "0"), "argument --image-size: image_size must be in [4, 4096], got 0"),
    (("--image-size", "-8"), "argument --image-size: image_size must be in [4, 4096], got -8"),
    (("--image-size", "30"), "image_size must be a multiple of 4, got 30"),
    (("--seed", "-1"), "argument --seed: seed must be in [0, 9223372036854775807], got -1"),
    (("--objects", "-2"), "argument --objects: objects must be in [1, 64], got -2"),
    (("--option", "free_destination=False"),
     "--option free_destination=False: not JSON (JSON spells it false); give a JSON value, e.g. "
     "true, 3, 0.5, \"text\""),
])
def test_eval_refuses_each_bad_value_in_one_line_and_writes_nothing(capsys, tmp_path, args, says):
    argv = [*_EVAL, "--out", tmp_path / "out", *args]
    if "--option" in args:
        argv[argv.index("rand")] = "ha"
    code, line = _refused(capsys, *argv)
    assert code == 2 and line == f"ha eval: error: {says}"
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("kind, text, value", [
    (bool, "false", False), (bool, "true", True), (float, "3", 3), (float | None, "null", None),
    (str, "argmax", "argmax"), (str, '"argmax"', "argmax"), (str | None, "isolate", "isolate"),
    (int, "4", 4), (None, "[1, 2]", [1, 2]),
])
def test_an_option_is_json_of_its_declared_type(kind, text, value):
    got = parse_option("k", text, kind)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize("kind, text, says", [
    (bool, "False", "--option k=False: not JSON (JSON spells it false)"),
    (bool, "0", "--option k must be bool, got 0"),
    (bool, '"false"', "--option k must be bool, got \"false\""),
    (int, "3.5", "--option k must be int, got 3.5"),
    (int, "true", "--option k must be int, got true"),
    (float, "NaN", "--option k=NaN: NaN is not a finite number"),
    (float, "1e999", "--option k=1e999: not a finite number"),
    (None, "Infinity", "--option k=Infinity: Infinity is not a finite number"),
    (None, "None", "--option k=None: not JSON (JSON spells it null)"),
])
def test_an_option_that_is_not_json_or_not_of_its_type_is_refused(kind, text, says):
    with pytest.raises(UsageError) as err:
        parse_option("k", text, kind)
    assert str(err.value).startswith(says)


def test_ha_options_are_typed_by_the_control_config(tmp_path):
    from ha_lab.cli.eval import _options

    args = cli.build_parser().parse_args(
        ["eval", "--env", "block-rearrange", "--out", str(tmp_path), "--option",
         "free_destination=false", "--option", "sample=argmax", "--option", "min_present=0.25"])
    assert _options(args)["control"] == {"free_destination": False, "sample": "argmax",
                                         "min_present": 0.25}
    args.option = ["min_present=\"a\""]
    with pytest.raises(UsageError, match=r"^--option min_present must be float or null, got"):
        _options(args)


@pytest.mark.parametrize("method, option, says", [
    ("rand", "nonsense=1", "unknown rand option(s) ['nonsense']; known: none"),
    ("bc", "thread=2", "unknown bc option(s) ['thread']; known: ['threads']"),
    ("mgs", "graph=x", "unknown mgs option(s) ['graph']; known: ['mgs_graph']"),
    ("mpc", "horizon=1.5", "--option horizon must be int, got 1.5"),
    ("ha", "nonsense=1", "unknown ha control option(s) ['nonsense']; known: "),
])
def test_an_option_the_method_does_not_take_is_refused(tmp_path, method, option, says):
    """Found by hand (issue 40's sweep): ``ha eval --method rand --option nonsense=1`` ran and
    ignored it."""
    from ha_lab.cli.eval import _options

    args = cli.build_parser().parse_args(
        ["eval", "--env", "block-rearrange", "--method", method, "--out", str(tmp_path),
         "--option", option])
    with pytest.raises(UsageError) as err:
        _options(args)
    assert str(err.value).startswith(says)


def test_a_method_registered_at_run_time_takes_any_option(tmp_path, monkeypatch):
    from ha_lab.cli.eval import _options
    from ha_lab.eval import methods

    monkeypatch.setitem(methods.METHODS, "mine", "ha_lab.eval.methods:build_rand")
    args = cli.build_parser().parse_args(
        ["eval", "--env", "block-rearrange", "--method", "mine", "--out", str(tmp_path),
         "--option", "depth=3"])
    assert _options(args) == {"depth": 3}


@pytest.mark.parametrize("args, says", [
    (("--horizon-factor", "nan"), "argument --horizon-factor: must be a finite number, got 'nan'"),
    (("--episodes", "0"), "argument --episodes: must be in [1, 1000000], got 0"),
    (("--seed", "-1"), "argument --seed: must be in [0, 2147483647], got -1"),
    (("--objects", "-2"), "argument --objects: must be in [1, 64], got -2"),
    (("--objects", "16"), "num_objects: block-rearrange holds 1..15 objects, got 16"),
])
def test_rollout_refuses_each_bad_value_in_one_line(capsys, args, says):
    code, line = _refused(capsys, "rollout", "--env", "block-rearrange", *args)
    assert code == 2 and line == f"ha rollout: error: {says}"


@pytest.mark.parametrize("args, says", [  # the flags' ranges are meta.json's (META_LIMITS)
    (("--image-size", "0"), "generate: error: argument --image-size: must be in [1, 4096], got 0"),
    (("--image-size", "-8"), "generate: error: argument --image-size: must be in [1, 4096], got "
                             "-8"),
    (("--image-size", "3"), "error: image_size must be a multiple of 4 (dSLATE's token grid is "
                            "image / 4), got 3"),
    (("--seed", "-1"), "generate: error: argument --seed: must be in [0, 9223372036854775807], "
                       "got -1"),
    (("--episodes", "0"), "generate: error: argument --episodes: must be in [1, 1000000000], got "
                          "0"),
    (("--objects", "-2"), "generate: error: argument --objects: must be in [1, 64], got -2"),
    (("--objects", "16"), "error: num_objects: block-rearrange holds 1..15 objects, got 16"),
])
def test_data_generate_refuses_each_bad_value_in_one_line_and_leaves_no_dir(capsys, tmp_path,
                                                                            args, says):
    code, line = _refused(capsys, "data", "generate", "--env", "block-rearrange", "--episodes", 2,
                          "--out", tmp_path / "ds", *args)
    assert code == 2 and line == f"ha data{' ' if says.startswith('g') else ': '}{says}"
    assert not (tmp_path / "ds").exists()


def test_an_unknown_env_is_named_as_such_not_as_a_graph_to_build():
    from ha_lab.eval.methods import MethodSpec

    with pytest.raises(UsageError) as err:
        MethodSpec("ha", "foo")
    assert str(err.value) == ("unknown env 'foo'; choose one of block-rearrange, block-stack, "
                              "tabletop-rearrange, tabletop-rearrange-continuous")
    assert "graph" not in str(err.value)


def test_no_bare_nan_is_written_to_json(tmp_path):
    from ha_lab.eval.report import write_results

    with pytest.raises(UsageError) as err:
        json_text({"rows": [{"mean": 0.5}, {"se": math.nan}]}, "x.json")
    assert str(err.value) == ("refusing to write x.json: rows[1].se is not a finite number (JSON "
                              "has no NaN or infinity)")
    row = {"env": "block-rearrange", "method": "rand", "entities": "oracle", "setting": "complete",
           "objects": 2, "mean": math.nan, "se": 0.0, "seeds": 1, "episodes": 1, "horizon": 2.0}
    with pytest.raises(UsageError, match="results.json: \\[0\\].mean is not a finite number"):
        write_results([row], tmp_path / "out")
    assert not (tmp_path / "out" / "results.json").exists()
    with pytest.raises(UsageError, match="inf is|is not a finite"):
        write_json(tmp_path / "w.json", {"lr": math.inf})
    assert not (tmp_path / "w.json").exists()
    write_json(tmp_path / "w.json", {"lr": 1e-3})
    assert json.loads((tmp_path / "w.json").read_text()) == {"lr": 1e-3}
