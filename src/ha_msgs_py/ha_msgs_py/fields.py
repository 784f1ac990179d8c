"""Config fields declared once: command-line flags and ROS parameter tables derived from a frozen
dataclass, so that a new field is one line.

A field documents itself with :func:`described`::

    lr: float = described(4e-4, "peak lr of everything but the dVAE", group="optimisation")

(``help``: the flag's help and the parameter's description; ``choices``: the allowed values;
``range``: inclusive (from, to) of a number, ``math.inf`` for no upper bound; ``group``: the
argparse group of its flag; ``aliases``: more flag names, e.g. an older short one). A field
without a default (``dataclasses.MISSING``) makes a required flag; ``default_factory`` gives a
mutable default. A field whose type admits None may always be None ("unset": its choices and
range apply to set values).

* :func:`add_flags` adds one ``--field-name`` flag per field: the type from the annotation
  (``int``, ``float``, ``str``, ``bool`` as ``--x/--no-x``, ``X | None`` as X, ``tuple[X, ...]``
  as one or more X), the help, choices and range from the field; a value outside them, or a
  non-finite float (``nan``, ``inf``), is refused by argparse with a one-line error. The default
  is None, "the preset's", unless asked for the dataclass's own or an instance's values.
  :func:`flag_values` reads the flags back as keyword arguments.
* :func:`ros_params` makes the :class:`~ha_msgs_py.params.Param` table of a node config (default,
  description, range, choices).
* :func:`check_fields` refuses a config whose values lie outside their choices or range, or
  whose floats are not finite.
* :func:`bounded_float` and :func:`bounded_int` are the argparse ``type`` of hand-written float
  and int flags: NaN and infinities, and numbers outside their declared range, refused
  (:func:`finite_float`: a float of any finite value). Every numeric flag of ``ha`` declares its
  range, derived or hand-written: its ``type`` carries it as ``.range``
  (``tests/integration/test_flag_ranges.py``).
* :func:`action_parsers` makes an ``ha`` command of actions (``ha graph build | show``).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import types
import typing
from typing import Any

from .errors import UsageError
from .params import Param

__all__ = ["described", "add_flags", "flag_values", "ros_params", "check_fields", "flag_name",
           "doc_summary", "finite_float", "bounded_float", "bounded_int", "action_parsers"]


def described(default: Any, help: str, *, choices: tuple | None = None,
              range: tuple[float, float] | None = None, group: str | None = None,
              aliases: tuple[str, ...] = (), default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with ``default`` and its documentation (module docstring)."""
    listed = tuple(choices) if choices is not None else None
    meta = {"help": help, "choices": listed, "range": range, "group": group,
            "aliases": tuple(aliases)}
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


def flag_name(name: str) -> str:
    """The flag of a field: ``batch_size`` -> ``--batch-size``."""
    return "--" + name.replace("_", "-")


def _meta(f: dataclasses.Field) -> dict:
    if "help" not in f.metadata:
        raise TypeError(f"field {f.name} is not described (declare it with fields.described)")
    return dict(f.metadata)


def _kind(annotation) -> tuple[type, bool]:
    """(element type, is a tuple) of ``X``, ``X | None`` or ``tuple[X, ...]``."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        if len(args) != 1:
            raise TypeError(f"cannot make a flag of {annotation}")
        return _kind(args[0])
    if typing.get_origin(annotation) is tuple:
        return args[0], True
    if annotation in (int, float, str, bool):
        return annotation, False
    raise TypeError(f"cannot make a flag of {annotation}")


def _in_range(name: str, value, rng) -> None:
    lo, hi = rng
    if not lo <= value <= hi:
        raise UsageError(f"{name} must be in [{lo}, {hi}], got {value}")


def finite_float(text: str) -> float:
    """argparse ``type=``: a float that is finite (``nan``, ``inf`` refused in one line)."""
    value = float(text)  # a ValueError: argparse says "invalid float value"
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


finite_float.__name__ = "float"


def bounded_int(lo: int, hi: int):
    """argparse ``type=``: an int in [lo, hi] (anything else refused in one line)."""
    def convert(text: str) -> int:
        value = int(text)  # a ValueError: argparse says "invalid int value"
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo}, {hi}], got {value}")
        return value

    convert.__name__ = "int"
    convert.range = (lo, hi)
    return convert


def bounded_float(lo: float, hi: float = math.inf, *, above: bool = False):
    """argparse ``type=``: a finite float in [lo, hi] (``above``: in (lo, hi], for a quantity
    that must be positive, such as a timeout); anything else refused in one line."""
    def convert(text: str) -> float:
        value = finite_float(text)
        if value < lo or above and value == lo or value > hi:
            where = f"{'(' if above else '['}{lo}, {hi}{')' if math.isinf(hi) else ']'}"
            raise argparse.ArgumentTypeError(f"must be in {where}, got {text}")
        return value

    convert.__name__ = "float"
    convert.range = (lo, hi)
    return convert


def _converter(kind: type, name: str, rng):
    def convert(text: str):
        value = finite_float(text) if kind is float else kind(text)
        if rng is not None:
            try:
                _in_range(name, value, rng)
            except UsageError as exc:
                raise argparse.ArgumentTypeError(str(exc)) from None
        return value

    convert.__name__ = kind.__name__  # named in argparse's "invalid int value" message
    convert.range = rng
    return convert


def _selected(cls, skip: tuple[str, ...], only: tuple[str, ...] | None) -> list:
    return [f for f in dataclasses.fields(cls)
            if f.name not in skip and (only is None or f.name in only)]


def add_flags(parser, cls, *, groups: dict | None = None, defaults: Any = False,
              skip: tuple[str, ...] = (), only: tuple[str, ...] | None = None) -> list[str]:
    """Add a flag for every field of the dataclass ``cls`` but ``skip`` (of ``only``, where
    given); returns the field names.

    ``groups`` maps a field's ``group`` to the argparse group that gets its flag (others go to
    ``parser``). With ``defaults`` True each flag defaults to the field's default, with an
    instance of ``cls`` to that instance's value, else to None. A field without a default makes
    a required flag.
    """
    hints = typing.get_type_hints(cls)
    names = []
    for f in _selected(cls, skip, only):
        meta = _meta(f)
        kind, many = _kind(hints[f.name])
        target = (groups or {}).get(meta["group"], parser)
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        default = None
        if defaults is True and not required:
            default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        elif defaults is not True and defaults is not False:
            default = getattr(defaults, f.name)
        if many and default is not None:
            default = list(default)
        kw: dict[str, Any] = {"dest": f.name, "default": default, "help": meta["help"],
                              "required": required}
        if kind is bool:
            kw["action"] = argparse.BooleanOptionalAction
        else:
            kw["type"] = _converter(kind, f.name, meta["range"])
            if meta["choices"] is not None:
                kw["choices"] = meta["choices"]
            if many:
                kw["nargs"] = "+"
        target.add_argument(flag_name(f.name), *meta.get("aliases", ()), **kw)
        names.append(f.name)
    return names


def flag_values(args: argparse.Namespace, cls, *, skip: tuple[str, ...] = (),
                only: tuple[str, ...] | None = None) -> dict[str, Any]:
    """The flags of :func:`add_flags` as keyword arguments of ``cls`` (lists back to tuples)."""
    out = {}
    for f in _selected(cls, skip, only):
        value = getattr(args, f.name)
        out[f.name] = tuple(value) if isinstance(value, list) else value
    return out


def ros_params(cls) -> dict[str, Param]:
    """The ROS parameter table of a node config: one :class:`Param` per field, in field order."""
    table = {}
    for f in dataclasses.fields(cls):
        meta = _meta(f)
        table[f.name] = Param(f.default, meta["help"], range=meta["range"],
                              choices=meta["choices"])
    return table


def _admits_none(f: dataclasses.Field) -> bool:
    """Whether the field's type admits None (``X | None``, ``Optional[X]``)."""
    if isinstance(f.type, str):  # postponed annotations
        return "None" in f.type or "Optional" in f.type
    return type(None) in typing.get_args(f.type)


def check_fields(config) -> None:
    """Raise :class:`UsageError` (one line) for a field outside its declared choices or range
    (None passes where the field's type admits it)."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"{f.name} must be a finite number, got {value}")
        if value is None and _admits_none(f):
            continue
        choices, rng = f.metadata.get("choices"), f.metadata.get("range")
        if choices is not None and value not in choices:
            listed = ", ".join(map(repr, choices))
            raise UsageError(f"{f.name} must be one of {listed}, got {value!r}")
        if rng is not None and value is not None:
            for item in value if isinstance(value, tuple) else (value,):  # a tuple: each item
                _in_range(f.name, item, rng)


def doc_summary(doc: str | None) -> str:
    """A command's description: the first paragraph of its module docstring, on one line."""
    return " ".join((doc or "").strip().split("\n\n")[0].split())


def action_parsers(subparsers, command: str, help: str):
    """``ha <command> ACTION``: the command's parser, an ACTION required; returns
    ``add(action, help, **kw)``, which adds one action's parser (its defaults shown in --help)."""
    sub = subparsers.add_parser(command, help=help).add_subparsers(dest=f"{command}_command",
                                                                   metavar="ACTION")
    sub.required = True

    def add(action: str, help: str, **kw) -> argparse.ArgumentParser:
        kw.setdefault("formatter_class", argparse.ArgumentDefaultsHelpFormatter)
        return sub.add_parser(action, help=help, **kw)

    return add
