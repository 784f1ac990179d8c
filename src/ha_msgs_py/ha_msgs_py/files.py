"""Files every package writes or reads the same way: atomic writes and versioned JSON documents.

An atomic write goes to a temporary file beside the target (a name unique to the writer, ending
in ``.tmp``), is flushed to disk and renamed over the target, so a reader (or a run killed at any
moment) sees the previous complete file or the new one, never half of one. A versioned JSON
document is a JSON object whose ``"format"`` names what it is; :func:`read_versioned_json`
refuses anything else with one line naming the file.
"""
from __future__ import annotations

import json
import os
import secrets
from collections.abc import Callable, Container
from pathlib import Path

__all__ = ["atomic_write", "atomic_write_text", "read_versioned_json"]


def atomic_write(path: str | os.PathLike, write: Callable[[Path], object]) -> Path:
    """``write(tmp)`` writes the whole file to ``tmp``; it is then synced and renamed to ``path``.

    The temporary file is removed if ``write`` fails. Returns ``path``.
    """
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    try:
        write(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def read_versioned_json(path: str | os.PathLike, formats: Container[str], error: type[Exception],
                        *, missing: str, wrong_format: str) -> dict:
    """The JSON object in ``path`` whose ``"format"`` is one of ``formats``.

    Raises ``error(missing)`` if the file does not exist, ``error("<path> is corrupt: ...")`` if it
    is not JSON text, and ``error(wrong_format)`` if it is not an object of one of the formats; the
    caller checks its own fields (versions, sections) on the returned dict.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise error(missing) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{path} is corrupt: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") not in formats:
        raise error(wrong_format)
    return doc
