"""Files every package writes or reads the same way: atomic writes and versioned JSON documents.

An atomic write goes to a temporary file beside the target (a name unique to the writer, ending
in ``.tmp``), is flushed to disk and renamed over the target, so a reader (or a run killed at any
moment) sees the previous complete file or the new one, never half of one. A write that fails
(a full disk: ``ENOSPC``) removes its temporary file and raises an ``OSError`` that names the
target file. :func:`remove_stale_temporaries` removes the temporary files a killed writer left.
:func:`replace_dir` replaces a whole directory as one unit (a new one written beside it, then
renamed), and :func:`finished_dir` finds it again after a kill between the renames.
:func:`read_image` reads a picture (PNG, JPEG) or says in one line why it cannot.
:func:`make_dir` makes an output directory, saying why a path cannot be one (a symlink loop is
not "File exists"); :func:`append_text` appends to a log, naming it when that fails.

A versioned JSON document is a JSON object whose ``"format"`` names what it is;
:func:`read_versioned_json` refuses anything else with one line naming the file. Every JSON file
HA writes goes through :func:`json_text`: a non-finite number (NaN, inf) is refused with one line
naming the file and the field, never written (bare ``NaN`` is not JSON).
"""
from __future__ import annotations

import errno
import json
import math
import os
import re
import secrets
import shutil
from collections.abc import Callable, Collection, Container
from pathlib import Path

from .errors import UsageError

__all__ = ["atomic_write", "atomic_write_text", "atomic_write_bytes", "append_text", "make_dir",
           "write_json", "json_text", "replace_dir", "finished_dir", "remove_stale_temporaries",
           "read_versioned_json", "read_image"]

#: the temporary name of an atomic write: ``<name>.<pid>-<8 hex>.tmp``
_TMP = re.compile(r"^(?P<name>.+)\.(?P<pid>\d+)-[0-9a-f]{8}\.tmp$")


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
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.errno is not None and exc.filename in (None, str(tmp), tmp):  # name the target
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def _write_all(f, data: bytes) -> None:
    f.write(data)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """:func:`atomic_write` of bytes already in memory."""
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            _write_all(f, data)
    return atomic_write(path, write)


def append_text(path: str | os.PathLike, text: str) -> Path:
    """Append ``text`` to ``path`` (a log); a failure (a full disk) is an OSError naming it."""
    path = Path(path)
    try:
        with path.open("a", newline="") as f:
            f.write(text)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
    return path


def make_dir(path: str | os.PathLike) -> Path:
    """``path`` as a directory, made with its parents where missing; returns it.

    A path that cannot be one is an OSError naming it and saying why: a symlink loop ("Too many
    levels of symbolic links", where ``Path.mkdir`` says "File exists"), a dangling symlink, a
    file, a read-only parent, a name too long.
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise _not_a_dir(path) from None
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror or str(exc), str(exc.filename or path)) from None
    return path


def _not_a_dir(path: Path) -> OSError:
    """Why ``path``, which exists as a name, is no directory (an OSError naming it)."""
    try:
        os.stat(path)  # follows the links: a loop or a dangling one fails here
    except OSError as exc:
        why = exc.strerror or str(exc)
        if exc.errno == errno.ENOENT and path.is_symlink():
            why = f"a symbolic link to {os.readlink(path)}, which does not exist"
        return OSError(exc.errno, why, str(path))
    return OSError(errno.ENOTDIR, "Not a directory (a file is in the way)", str(path))


def json_text(obj, path: str | os.PathLike, **kw) -> str:
    """``json.dumps(obj, **kw)`` refusing non-finite numbers: a :class:`UsageError` (a
    ValueError) naming ``path`` and the first field (``[3].se``) that holds one."""
    try:
        return json.dumps(obj, allow_nan=False, **kw)
    except ValueError:
        where = _non_finite(obj, "")
        raise UsageError(f"refusing to write {path}: {where or 'a value'} is not a finite number "
                         f"(JSON has no NaN or infinity)") from None


def _non_finite(obj, where: str) -> str | None:
    if isinstance(obj, float) and not math.isfinite(obj):
        return where or "the document"
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(
        obj, (list, tuple)) else ()
    for key, value in items:
        found = _non_finite(value, f"{where}[{key}]" if isinstance(key, int) else
                            f"{where}.{key}" if where else str(key))
        if found:
            return found
    return None


def write_json(path: str | os.PathLike, obj, *, indent: int | None = 2, **kw) -> Path:
    """Atomically write ``obj`` as JSON text (ending in a newline); non-finite numbers refused
    (:func:`json_text`) before anything is written."""
    return atomic_write_text(path, json_text(obj, path, indent=indent, **kw) + "\n")


def replace_dir(directory: str | os.PathLike, write: Callable[[Path], object],
                owned: Collection[str]) -> Path:
    """``write(new)`` fills a new directory beside ``directory``, which it then replaces as one
    unit: a run killed at any moment leaves the old directory or the new one readable (through
    :func:`finished_dir`). A ``directory`` holding entries other than ``owned`` (the names the
    writer makes) is refused, so nothing else is ever lost. Returns ``directory``.

    Steps: ``.NAME.<pid>-<hex>.partial`` is written and synced, renamed to ``.NAME.new`` (complete
    from then on), ``NAME`` is renamed to ``.NAME.old``, ``.NAME.new`` to ``NAME``, and
    ``.NAME.old`` is removed.
    """
    root = Path(directory)
    if os.path.lexists(root) and not root.is_dir():
        if root.exists():
            raise UsageError(f"{root} exists and is not a directory")
        raise _not_a_dir(root)  # a symlink loop, or one to nowhere
    foreign = sorted(p.name for p in root.iterdir()
                     if p.name not in owned) if root.is_dir() else []
    if foreign:
        raise UsageError(f"{root} holds other files than {', '.join(sorted(owned))} "
                         f"({foreign[:3]}); write into a new directory")
    make_dir(root.parent)
    staging = root.parent / f".{root.name}.{os.getpid()}-{secrets.token_hex(4)}.partial"
    ready, old = _beside(root, "new"), _beside(root, "old")
    try:
        staging.mkdir()
        write(staging)
        for path in sorted(staging.rglob("*")):  # the files of its folders too
            if path.is_file():
                with open(path, "rb") as f:
                    os.fsync(f.fileno())
        shutil.rmtree(ready, ignore_errors=True)
        os.rename(staging, ready)
    except OSError as exc:
        shutil.rmtree(staging, ignore_errors=True)
        if exc.errno is not None:  # name the file meant, not the staging copy
            name = str(exc.filename or root).replace(str(staging), str(root))
            raise OSError(exc.errno, exc.strerror or str(exc), name) from None
        raise
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)
    if root.exists():
        os.rename(root, old)
    os.rename(ready, root)
    shutil.rmtree(old, ignore_errors=True)
    return root


def _beside(root: Path, what: str) -> Path:
    return root.parent / f".{root.name}.{what}"


def finished_dir(directory: str | os.PathLike) -> Path:
    """The directory to read: ``directory``, or the complete replacement that a
    :func:`replace_dir` killed between its two renames left beside it."""
    root = Path(directory)
    ready = _beside(root, "new")
    return ready if not root.exists() and ready.is_dir() else root


def remove_stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Remove the temporary files of atomic writes in ``directory`` whose writer is gone (a
    killed run's); those of a live process are kept. Returns the paths removed."""
    removed = []
    for tmp in Path(directory).glob("*.tmp"):
        match = _TMP.match(tmp.name)
        if match is None or _alive(int(match["pid"])):
            continue
        tmp.unlink(missing_ok=True)
        removed.append(tmp)
    return removed


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return False  # this process writes nothing while it cleans up
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    return True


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


def read_image(path: str | os.PathLike):
    """The picture at ``path`` as a uint8 array [H, W, C] (imageio), or a ``ValueError`` of one
    line naming the file: missing, unreadable, or not an image format imageio knows (whose own
    message suggests plugins to install)."""
    import imageio.v3 as iio
    import numpy as np

    try:
        image = np.asarray(iio.imread(path))
    except Exception as exc:  # the OS's error, or imageio's: no plugin reads it, or the plugin's
        text = getattr(exc, "strerror", None) or str(exc).strip() or type(exc).__name__
        first = text.splitlines()[0]
        if "backend" in first or "plugin" in first:
            first = "not an image file (PNG or JPEG)"
        raise ValueError(f"cannot read image {path}: {first}") from None
    if image.dtype != np.uint8:
        raise ValueError(f"{path}: expected 8-bit colour, got {image.dtype}")
    return image
