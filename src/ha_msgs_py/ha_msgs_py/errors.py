"""The errors HA raises on purpose: bad input, a bad file, or an operation that cannot proceed.

Every package's own error types derive from :class:`HAError`, so a front end (the ``ha`` CLI, a
node) reports these with one clear line and lets anything else (a bug, or numpy's and scipy's
own complaints) surface with its traceback. Each keeps the builtin base it always had
(``ValueError`` for bad values, ``RuntimeError`` for a failed operation), so existing
``except ValueError`` handlers go on working.
"""
from __future__ import annotations

__all__ = ["HAError", "UsageError", "OperationError", "CodecError"]


class HAError(Exception):
    """Base of HA's intended errors; the message names the file, field or value at fault."""


class UsageError(HAError, ValueError):
    """A bad argument, option, configuration value or input array."""


class OperationError(HAError, RuntimeError):
    """An operation that cannot proceed (a missing library, a failed start, a timeout)."""


class CodecError(HAError, ValueError):
    """A message cannot be decoded into (or encoded from) HA's numpy types
    (:mod:`ha_msgs_py.codecs`)."""
