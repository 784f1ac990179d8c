"""What made a result: the git commit of the code that ran and the command line that ran it.

Every results row (``ha eval``) and every benchmark JSON records :func:`provenance`, so a number
can be traced to the code and the command that produced it. The commit is the one checked out
where this package's source lives (``None`` for an install outside a git checkout); ``git_dirty``
says whether tracked files differed from it, which makes the commit a lower bound on what ran.
"""
from __future__ import annotations

import os
import shlex
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

__all__ = ["provenance", "command_line", "git_state"]

_SOURCE = Path(__file__).resolve().parent


def _git(*args: str, cwd: Path) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(cwd), *args], capture_output=True, text=True,
                              timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


@lru_cache(maxsize=8)
def git_state(where: Path = _SOURCE) -> tuple[str | None, bool | None]:
    """(commit sha, dirty) of the checkout holding ``where``; (None, None) outside git."""
    sha = _git("rev-parse", "HEAD", cwd=where)
    if not sha:
        return None, None
    status = _git("status", "--porcelain", "--untracked-files=no", cwd=where)
    return sha, None if status is None else bool(status)


def command_line(argv: list[str] | None = None) -> str:
    """The command as a shell would take it: the program's name (or its path relative to the
    current folder, for a script inside it) and the arguments, quoted."""
    argv = list(sys.argv if argv is None else argv)
    if not argv:
        return ""
    prog = Path(argv[0])
    if prog.is_absolute():
        try:
            prog = prog.relative_to(Path.cwd())
        except ValueError:
            prog = Path(prog.name)
    return shlex.join([os.fspath(prog), *argv[1:]])


def provenance(argv: list[str] | None = None, where: Path = _SOURCE) -> dict:
    """``{"git_commit", "git_dirty", "command"}`` of this process (``argv`` defaults to sys.argv;
    the commit is that of the checkout holding ``where``, this package's source by default)."""
    sha, dirty = git_state(where)
    return {"git_commit": sha, "git_dirty": dirty, "command": command_line(argv)}
