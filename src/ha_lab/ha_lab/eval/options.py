"""``--option KEY=JSON``: the declared type of each method option and the parsing of a value
(``ha eval``, ``ha sweep``), apart from the CLI so that the sweep's grid reads values the same
way."""
from __future__ import annotations

import json

from ha_msgs_py.errors import UsageError

__all__ = ["METHOD_OPTIONS", "option_types", "split_option", "parse_option"]

#: each built-in method's options and their declared types (ha's are ControlConfig's fields);
#: a method registered at run time (``register_method``) declares none, so any option reaches it
METHOD_OPTIONS: dict[str, dict[str, type]] = {
    "rand": {},
    "mpc": {"threads": int, "compile": bool, "horizon": int, "iterations": int,
            "population": int, "elite_ratio": float, "slot_iterations": int},
    "mgs": {"mgs_graph": str},
    "bc": {"threads": int},
    "iql": {"threads": int},
}


def option_types(method: str) -> dict | None:
    """Option name -> type: for ha every :class:`ha_planner.control.ControlConfig` field, for the
    other built-in methods :data:`METHOD_OPTIONS`; None for a method that declares none."""
    if method != "ha":
        return dict(METHOD_OPTIONS[method]) if method in METHOD_OPTIONS else None
    import typing
    from dataclasses import fields

    from ha_planner.control import ControlConfig

    hints = typing.get_type_hints(ControlConfig)
    return {f.name: hints[f.name] for f in fields(ControlConfig)}


def split_option(item: str) -> tuple[str, str]:
    """``KEY=TEXT`` -> (KEY, TEXT), refused in one line without a key or ``=``."""
    key, sep, value = item.partition("=")
    if not sep or not key:
        raise UsageError(f"--option needs KEY=JSON, got {item!r}")
    return key, value


def _no_constant(name: str):
    raise ValueError(f"{name} is not a finite number")


def parse_option(key: str, text: str, kind=None):
    """One ``--option`` value: JSON (NaN and infinities refused), bare text only where ``kind``
    admits a string, and of type ``kind`` (``bool``, ``int``, ``float``, ``str``, ``X | None``;
    None: any JSON value)."""
    import math
    import typing

    allowed = tuple(typing.get_args(kind)) or (kind,) if kind is not None else ()
    try:
        value = json.loads(text, parse_constant=_no_constant)
    except ValueError as exc:
        if str in allowed:
            return text
        hint = (f" (JSON spells it {text.lower()})" if text in ("True", "False")
                else " (JSON spells it null)" if text == "None" else "")
        reason = str(exc) if "finite" in str(exc) else "not JSON"
        raise UsageError(f"--option {key}={text}: {reason}{hint}; give a JSON value, e.g. true, "
                         f"3, 0.5, \"text\"") from None
    if isinstance(value, float) and not math.isfinite(value):  # 1e999 parses as inf
        raise UsageError(f"--option {key}={text}: not a finite number")
    if allowed and not any(_is_kind(value, k) for k in allowed):
        names = " or ".join("null" if k is type(None) else k.__name__ for k in allowed)
        raise UsageError(f"--option {key} must be {names}, got {text}")
    return value


def _is_kind(value, kind) -> bool:
    if kind is type(None):
        return value is None
    if isinstance(value, bool) or kind is bool:
        return isinstance(value, bool) and kind is bool
    return isinstance(value, (int, float)) if kind is float else isinstance(value, kind)
