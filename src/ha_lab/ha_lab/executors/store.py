"""Finished units kept on disk, so that a killed run resumes where it stopped on any executor.

A job's units live in ``ROOT/<key>/<unit>.json`` (each written atomically when its value reaches
the driver; nothing for a unit that failed), beside ``job.json``, what the key was made of. The
key is a hash of the job (what its units compute), the git commit of the code and the contents
of the files it reads (a graph's arrays, a checkpoint), so a unit is reused only for the
same computation: edit the job, the code or a named file and its units run again.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from ha_msgs_py.files import atomic_write_text, json_text
from ha_msgs_py.provenance import git_state

__all__ = ["UnitStore", "fingerprint"]


def fingerprint(path: str | Path) -> str:
    """SHA-256 of a file, or of a directory's files (names and bytes); a graph directory by its
    arrays (``graph.npz``: ``graph.json`` records the build's seconds)."""
    root = Path(path)
    if (root / "graph.npz").is_file():
        root = root / "graph.npz"
    files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
    digest = hashlib.sha256()
    for p in files:
        digest.update(str(p.relative_to(root) if p != root else p.name).encode())
        digest.update(p.read_bytes())
    return digest.hexdigest()


class UnitStore:
    """The finished units of one job (a JSON-able dict) under ``root``; ``files``: the paths
    the job reads (None entries skipped)."""

    def __init__(self, root: str | Path, job: dict, files=()) -> None:
        files = {str(p): fingerprint(p) for p in sorted({str(f) for f in files if f is not None})
                 if Path(p).exists()}
        self.job = {"job": job, "commit": git_state()[0], "files": files}
        text = json.dumps(self.job, sort_keys=True)
        self.dir = Path(root) / hashlib.sha256(text.encode()).hexdigest()[:16]

    def load(self, name: str):
        """A finished unit's value, or None (never run, or its file unreadable)."""
        try:
            return json.loads((self.dir / f"{name}.json").read_text())
        except (OSError, ValueError):
            return None

    def save(self, name: str, value) -> None:
        if not (self.dir / "job.json").exists():
            self.dir.mkdir(parents=True, exist_ok=True)
            atomic_write_text(self.dir / "job.json", json_text(self.job, self.dir, indent=2))
        path = self.dir / f"{name}.json"
        atomic_write_text(path, json_text(value, path))
