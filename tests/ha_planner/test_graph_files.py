"""load_graph's refusals, each in one line that names the file and the fault, and its env check
with the workspace it is given (graph_files)."""
from __future__ import annotations

import hashlib
import io
import json
import shutil

import numpy as np
import pytest

from ha_planner.graph_files import GraphFileError, load_graph, save_graph
from ha_planner.graph_meta import GraphMeta
from ha_planner.shipped import GRAPH_ROOT

SOURCE = GRAPH_ROOT / "block-rearrange-oracle"


@pytest.fixture
def graph_dir(tmp_path):
    root = tmp_path / "g"
    shutil.copytree(SOURCE, root)
    return root


def _doc(root):
    return json.loads((root / "graph.json").read_text())


def _write_doc(root, doc):
    (root / "graph.json").write_text(json.dumps(doc))


def _rewrite_npz(root, arrays):
    """Replace graph.npz and record its new checksum, so only the change under test is wrong."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    (root / "graph.npz").write_bytes(buf.getvalue())
    doc = _doc(root)
    doc["npz_sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    _write_doc(root, doc)


def _arrays(root):
    with np.load(root / "graph.npz") as data:
        return {k: data[k] for k in data.files}


def test_a_folder_without_graph_json_or_of_another_format_or_version(graph_dir, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(GraphFileError, match=f"^{empty} is not a graph directory: no graph.json$"):
        load_graph(empty)
    doc = _doc(graph_dir)
    _write_doc(graph_dir, doc | {"format": "other"})
    with pytest.raises(GraphFileError, match=r"graph\.json is not an ha-transition-graph file$"):
        load_graph(graph_dir)
    _write_doc(graph_dir, doc | {"version": 7})
    with pytest.raises(GraphFileError, match=r"json is format version 7; this code reads 1$"):
        load_graph(graph_dir)


def test_an_npz_that_lacks_an_array_or_disagrees_with_the_manifest(graph_dir):
    arrays = _arrays(graph_dir)
    _rewrite_npz(graph_dir, {k: v for k, v in arrays.items() if k != "centroids"})
    with pytest.raises(GraphFileError, match=r"graph\.npz lacks the array 'centroids'$"):
        load_graph(graph_dir)
    _rewrite_npz(graph_dir, arrays)
    doc = _doc(graph_dir)
    doc["arrays"]["edge_count"]["dtype"] = "<i4"  # the shape agrees, the dtype does not
    _write_doc(graph_dir, doc)
    with pytest.raises(GraphFileError, match=r"^edge_count in .*graph\.npz \(int64, .*\) does not "
                                             r"match graph\.json$"):
        load_graph(graph_dir)


@pytest.mark.parametrize("drop", ["the array's entry", "its dtype", "the manifest"])
def test_a_manifest_with_missing_entries_is_refused_by_name(graph_dir, drop):
    doc = _doc(graph_dir)
    if drop == "the array's entry":
        del doc["arrays"]["centroids"]
    elif drop == "its dtype":
        del doc["arrays"]["centroids"]["dtype"]
    else:
        del doc["arrays"]
    _write_doc(graph_dir, doc)
    with pytest.raises(GraphFileError, match=r"^centroids in .* does not match graph\.json$"):
        load_graph(graph_dir)


def test_arrays_that_make_no_graph_are_refused_naming_the_folder(graph_dir):
    arrays = _arrays(graph_dir)
    bad = arrays["edge_src"].copy()
    bad[0] = len(arrays["centroids"]) + 5
    _rewrite_npz(graph_dir, arrays | {"edge_src": bad})
    doc = _doc(graph_dir)
    with pytest.raises(GraphFileError, match=f"^{graph_dir}: "):
        load_graph(graph_dir)
    assert doc["num_nodes"] == len(arrays["centroids"])


def test_the_env_check_uses_the_workspace_it_is_given_and_names_the_folder(graph_dir):
    load_graph(graph_dir, "block-rearrange")  # the dataset's own workspace: fine
    with pytest.raises(Exception, match=f"^{graph_dir} was built for block-rearrange, not "
                                        f"block-stack$"):
        load_graph(graph_dir, "block-stack")
    tiny_low, tiny_high = [10.0, 10.0, 0.0], [10.01, 10.01, 0.01]
    with pytest.raises(Exception, match=f"^{graph_dir}: the pick point .* off the block-rearrange "
                                        r"workspace \[10\.0, 10\.0, 0\.0\]\.\.\[10\.01, 10\.01"):
        load_graph(graph_dir, "block-rearrange", tiny_low, tiny_high)


def test_a_meta_section_that_is_not_an_object_or_holds_unset_is_refused(tmp_path):
    with pytest.raises(ValueError, match="^here: meta is not a JSON object$"):
        GraphMeta.from_json([], source="here", error=ValueError)
    body = {"representation": "s", "isolate_metric": "cosine", "cluster_metric": "sqeuclidean",
            "bind_metric": "sqeuclidean", "unset": []}
    with pytest.raises(ValueError, match="^here: meta has unknown field 'unset'$"):
        GraphMeta.from_json(body, source="here", error=ValueError)
    graph = load_graph(SOURCE)
    save_graph(graph, tmp_path / "again")
    assert load_graph(tmp_path / "again").meta == graph.meta
