"""A transition graph's versioned files: ``graph.npz`` and ``graph.json``.

A graph is a directory with ``graph.npz`` (``allow_pickle=False``) and ``graph.json`` (format,
version, the metadata of :class:`ha_planner.graph_meta.GraphMeta`, the array manifest and the
npz's SHA-256). :func:`load_graph` checks all of it and raises :class:`GraphFileError` with the
reason; :func:`save_graph` writes both into a new directory that replaces the old as one unit.
"""
from __future__ import annotations

import hashlib
import os
import zipfile
from pathlib import Path

import numpy as np

from ha_msgs_py.files import (
    atomic_write,
    atomic_write_text,
    finished_dir,
    json_text,
    read_versioned_json,
    replace_dir,
)

from .graph import ARRAY_SCHEMA, OPTIONAL_SCHEMA, GraphError, TransitionGraph, check_for_env
from .graph_meta import GraphMeta

__all__ = ["FORMAT", "VERSION", "GraphFileError", "save_graph", "load_graph"]

FORMAT = "ha-transition-graph"
VERSION = 1
_NPZ, _JSON = "graph.npz", "graph.json"


class GraphFileError(GraphError):
    """A graph directory is missing, corrupt, of another format/version, or does not match."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _savez(path: Path, arrays: dict) -> None:
    with open(path, "wb") as f:  # a file object keeps numpy from appending another ".npz"
        np.savez_compressed(f, **arrays)


def save_graph(graph: TransitionGraph, directory: str | os.PathLike) -> Path:
    """Write ``graph.npz`` + ``graph.json`` into ``directory`` as one unit (``replace_dir``: a
    kill at any moment leaves the old graph or the new one); returns the directory."""
    return replace_dir(directory, lambda new: _write(graph, new), owned=(_NPZ, _JSON))


def _write(graph: TransitionGraph, root: Path) -> None:
    npz = root / _NPZ  # each write names its file when it fails (a full disk)
    atomic_write(npz, lambda tmp: _savez(tmp, graph.arrays()))
    doc = {
        "format": FORMAT, "version": VERSION, "meta": graph.meta.to_json(),
        "num_nodes": graph.num_nodes, "num_edges": graph.num_edges,
        "arrays": {k: {"dtype": v.dtype.str, "shape": list(v.shape)}
                   for k, v in graph.arrays().items()},
        "npz_sha256": _sha256(npz),
    }
    atomic_write_text(root / _JSON, json_text(doc, root / _JSON, indent=2, sort_keys=True))


def load_graph(directory: str | os.PathLike, env: str | None = None, workspace_low=None,
               workspace_high=None) -> TransitionGraph:
    """Read and validate a graph directory written by :func:`save_graph`.

    With ``env`` the graph must also suit that env (:func:`check_for_env`).
    """
    root = finished_dir(directory)
    doc = _read_json(root)
    npz = root / _NPZ
    if not npz.is_file():
        raise GraphFileError(f"{root} has {_JSON} but no {_NPZ}")
    if _sha256(npz) != doc.get("npz_sha256"):
        raise GraphFileError(f"{npz} does not match {_JSON} (checksum differs): corrupt or "
                             f"replaced")
    try:
        with np.load(npz, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise GraphFileError(f"{npz} is corrupt: {exc}") from None
    manifest = doc.get("arrays", {})
    for name, (dtype, _) in (ARRAY_SCHEMA | OPTIONAL_SCHEMA).items():
        if name not in arrays:
            if name in OPTIONAL_SCHEMA and name not in manifest:
                continue
            raise GraphFileError(f"{npz} lacks the array {name!r}")
        want = manifest.get(name, {})
        got = arrays[name]
        if (want.get("shape") != list(got.shape)
            or np.dtype(want.get("dtype", "V")) != np.dtype(dtype)):
            raise GraphFileError(f"{name} in {npz} ({got.dtype}, {got.shape}) does not match "
                                 f"{_JSON}")
    meta = GraphMeta.from_json(doc.get("meta"), source=str(root / _JSON), error=GraphFileError)
    try:
        graph = TransitionGraph(**{k: arrays[k] for k in ARRAY_SCHEMA | OPTIONAL_SCHEMA
                                   if k in arrays}, meta=meta)
    except GraphError as exc:
        raise GraphFileError(f"{root}: {exc}") from None
    if env is not None:
        check_for_env(graph, env, workspace_low, workspace_high, source=str(root))
    return graph


def _read_json(root: Path) -> dict:
    path = root / _JSON
    if not root.is_dir():
        raise GraphFileError(f"graph directory {root} does not exist")
    doc = read_versioned_json(path, (FORMAT,), GraphFileError,
                              wrong_format=f"{path} is not an {FORMAT} file",
                              missing=f"{root} is not a graph directory: no {_JSON}")
    if doc.get("version") != VERSION:
        raise GraphFileError(f"{path} is format version {doc.get('version')}; this code reads "
                             f"{VERSION}")
    return doc
