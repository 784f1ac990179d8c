"""ha_msgs_py.fields: flags and ROS parameter tables derived from described dataclass fields."""
import argparse
from dataclasses import dataclass, field

import pytest

from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import add_flags, check_fields, described, flag_values, ros_params
from ha_msgs_py.params import Param


@dataclass(frozen=True)
class Knobs:
    count: int = described(3, "how many", range=(1, 10))
    rate: float | None = described(None, "how fast", group="speed")
    mode: str = described("a", "which way", choices=("a", "b"))
    sizes: tuple[int, ...] = described((4, 5), "sizes to try")
    verbose: bool = described(True, "say more")


def _parser(**kw):
    p = argparse.ArgumentParser(prog="knobs")
    speed = p.add_argument_group("speed")
    names = add_flags(p, Knobs, groups={"speed": speed}, **kw)
    return p, speed, names


def test_every_field_becomes_one_flag_with_its_type_help_and_group():
    p, speed, names = _parser()
    assert names == ["count", "rate", "mode", "sizes", "verbose"]
    flags = {a.dest: a for a in p._actions if a.dest != "help"}
    assert set(flags) == set(names)
    assert flags["count"].option_strings == ["--count"] and flags["count"].help == "how many"
    assert flags["mode"].choices == ("a", "b") and flags["sizes"].nargs == "+"
    assert [a.dest for a in speed._group_actions] == ["rate"]
    args = p.parse_args(["--count", "7", "--rate", "0.5", "--mode", "b", "--sizes", "6", "7",
                         "--no-verbose"])
    assert flag_values(args, Knobs) == {"count": 7, "rate": 0.5, "mode": "b", "sizes": (6, 7),
                                        "verbose": False}
    assert Knobs(**flag_values(args, Knobs)).sizes == (6, 7)


def test_flags_default_to_none_or_to_the_field_default():
    p, _, _ = _parser()
    assert set(flag_values(p.parse_args([]), Knobs).values()) == {None}  # None: "the preset's"
    p, _, _ = _parser(defaults=True)
    assert flag_values(p.parse_args([]), Knobs) == {"count": 3, "rate": None, "mode": "a",
                                                    "sizes": (4, 5), "verbose": True}


@pytest.mark.parametrize("argv, message", [
    (["--count", "x"], "argument --count: invalid int value: 'x'"),
    (["--count", "11"], "argument --count: count must be in [1, 10], got 11"),
    (["--mode", "c"], "argument --mode: invalid choice: 'c'"),
    (["--rate", "fast"], "argument --rate: invalid float value: 'fast'"),
])
def test_a_bad_value_is_refused_in_one_line(capsys, argv, message):
    p, _, _ = _parser()
    with pytest.raises(SystemExit):
        p.parse_args(argv)
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"knobs: error: {message}"), last


def test_ros_params_carry_default_description_range_and_choices():
    @dataclass(frozen=True)
    class Node:
        seed: int = described(0, "the seed", range=(0, 99))
        env: str = described("x", "the env", choices=("x", "y"))
        period: float = described(1.0, "seconds")

    assert ros_params(Node) == {"seed": Param(0, "the seed", range=(0, 99)),
                                "env": Param("x", "the env", choices=("x", "y")),
                                "period": Param(1.0, "seconds")}


def test_check_fields_refuses_values_outside_choices_and_range():
    check_fields(Knobs())
    with pytest.raises(UsageError, match=r"^mode must be one of 'a', 'b', got 'c'$"):
        check_fields(Knobs(mode="c"))
    with pytest.raises(UsageError, match=r"^count must be in \[1, 10\], got 0$"):
        check_fields(Knobs(count=0))


def test_an_undescribed_field_or_an_unknown_type_is_refused():
    @dataclass(frozen=True)
    class Bare:
        n: int = 0

    @dataclass(frozen=True)
    class Odd:
        d: dict = field(default=None,
                        metadata={"help": "?", "choices": None, "range": None, "group": None})

    with pytest.raises(TypeError, match="not described"):
        ros_params(Bare)
    with pytest.raises(TypeError, match="cannot make a flag"):
        add_flags(argparse.ArgumentParser(), Odd)


def test_fields_declared_in_a_test_keep_their_group_optional_type_bounds_and_tuple_defaults():
    """Dataclasses built here, not at import: the helpers run inside the test."""
    import typing

    @dataclass(frozen=True)
    class Late:
        first: int = described(1, "first", range=(1, 3))
        skipped: str = described("s", "skipped")
        old_style: typing.Optional[int] = described(None, "typing.Optional", group="g")
        sizes: tuple[int, ...] = described((2, 3), "sizes")

    p = argparse.ArgumentParser(prog="late")
    g = p.add_argument_group("g")
    assert add_flags(p, Late, groups={"g": g}, defaults=True, skip=("skipped",)) == [
        "first", "old_style", "sizes"]  # a skipped field does not end the list
    assert [a.dest for a in g._group_actions] == ["old_style"]
    args = p.parse_args(["--first", "3", "--old-style", "5"])  # 3: the range is inclusive
    assert (args.first, args.old_style, args.sizes) == (3, 5, [2, 3])
    assert flag_values(args, Late, skip=("skipped",)) == {"first": 3, "old_style": 5,
                                                          "sizes": (2, 3)}
    assert described(0, "h", group="x").metadata["group"] == "x"


def test_flags_of_some_fields_default_to_an_instances_values_and_unset_fields_pass_choices():
    from dataclasses import MISSING

    @dataclass(frozen=True)
    class Spec:
        name: str = described(MISSING, "required: no default")
        mode: str | None = described(None, "None: unset", choices=("a", "b"))
        count: int = described(3, "how many", range=(1, 10))
        tags: dict = described(MISSING, "a mutable default", default_factory=dict)

    p = argparse.ArgumentParser(prog="spec")
    assert add_flags(p, Spec, only=("name", "count"), defaults=Spec("x", count=7)) == [
        "name", "count"]
    assert p.parse_args(["--name", "y"]).count == 7  # the instance's value, not the field's
    with pytest.raises(SystemExit):
        p.parse_args([])  # --name is required
    assert flag_values(p.parse_args(["--name", "y"]), Spec, only=("count",)) == {"count": 7}
    check_fields(Spec("x"))  # mode None: the type admits it, so its choices do not apply
    with pytest.raises(UsageError, match=r"^mode must be one of 'a', 'b', got 'c'$"):
        check_fields(Spec("x", mode="c"))
    assert Spec("x").tags == {} and Spec("x").tags is not Spec("y").tags
