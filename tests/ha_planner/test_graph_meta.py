"""GraphMeta: every shipped graph.json reads into it and saves back the same document, and a
malformed meta section is refused in one line naming the file and the field."""
from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest

from ha_planner.graph_files import GraphFileError, load_graph, save_graph
from ha_planner.graph_meta import GraphConfig, GraphMeta
from ha_planner.shipped import GRAPH_ROOT

ROOT = Path(__file__).resolve().parents[2]
#: the package's own graphs (wherever it is installed) and, in a checkout, those under results/
PACKAGED = sorted(p.parent for p in GRAPH_ROOT.glob("*/graph.json"))
SHIPPED = PACKAGED + sorted({p.parent for p in (ROOT / "results").rglob("graph.json")})


def test_there_are_shipped_graphs_to_check():
    assert len(PACKAGED) >= 6
    assert (ROOT / "results").is_dir() is False or len(SHIPPED) >= 12


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: "/".join(p.parts[-3:]))
def test_a_shipped_graph_saves_back_the_same_graph_json(path, tmp_path):
    graph = load_graph(path)
    assert isinstance(graph.meta, GraphMeta) and isinstance(graph.meta.config, GraphConfig)
    save_graph(graph, tmp_path / "copy")
    written, shipped = ((tmp_path / "copy" / "graph.json").read_bytes(),
                        (path / "graph.json").read_bytes())
    assert json.loads(written) == json.loads(shipped)
    assert written == shipped  # byte for byte, the npz's checksum included


def test_fields_a_graph_json_lacks_stay_absent_and_nulls_stay_null(tmp_path):
    meta = GraphMeta.from_json({"representation": "s", "isolate_metric": "cosine",
                                "cluster_metric": "sqeuclidean",
                                "bind_metric": "sqeuclidean", "checkpoint": None})
    written = meta.to_json()
    assert written == {"representation": "s", "isolate_metric": "cosine",
                       "cluster_metric": "sqeuclidean",
                       "bind_metric": "sqeuclidean", "checkpoint": None}
    # GraphConfig's defaults when none is recorded
    assert meta.build == GraphConfig(representation="s")
    # set: written
    assert dataclasses.replace(meta, env="block-stack").to_json()["env"] == "block-stack"


def _corrupt(tmp_path, **changes) -> Path:
    src = SHIPPED[0]
    dst = tmp_path / "g"
    shutil.copytree(src, dst)
    doc = json.loads((dst / "graph.json").read_text())
    for k, v in changes.items():
        if v is dataclasses.MISSING:
            doc["meta"].pop(k)
        else:
            doc["meta"][k] = v
    (dst / "graph.json").write_text(json.dumps(doc))
    return dst


@pytest.mark.parametrize("changes, message", [
    ({"num_nodes": "many"}, "meta field 'num_nodes' must be an integer, got 'many'"),
    ({"num_nodes": True}, "meta field 'num_nodes' must be an integer, got True"),
    ({"env": 3}, "meta field 'env' must be a string, got 3"),
    ({"build_seconds": "1"}, "meta field 'build_seconds' must be a number, got '1'"),
    ({"bind_metric": dataclasses.MISSING}, "meta lacks the field 'bind_metric'"),
    ({"bind_metric": None}, "meta field 'bind_metric' must be a string, got None"),
    ({"colour": "red"}, "meta has unknown field 'colour'"),
    ({"representation": "pixels"},
     "meta field 'representation': unknown state representation 'pixels'"),
    ({"config": {"num_clusters": 3, "tint": 1}}, "meta field 'config' is not a GraphConfig: "),
    ({"entity_widths": {"z": 1}}, "meta field 'entity_widths' must map z, s and attn to integers"),
])
def test_a_malformed_meta_field_is_named_in_one_line(tmp_path, changes, message):
    path = _corrupt(tmp_path, **changes)
    with pytest.raises(GraphFileError) as info:
        load_graph(path)
    text = str(info.value)
    assert text.startswith(f"{path / 'graph.json'}: {message}") and "\n" not in text


def test_a_graph_saves_into_a_new_nested_folder_and_over_an_existing_one(tmp_path):
    graph = load_graph(PACKAGED[0])
    nested = tmp_path / "a" / "b" / "graph"
    save_graph(graph, nested)
    first = (nested / "graph.json").read_bytes()
    save_graph(graph, nested)  # again, into the folder that now exists
    assert (nested / "graph.json").read_bytes() == first
    (nested / "graph.npz").unlink()
    with pytest.raises(GraphFileError, match=r"has graph\.json but no graph\.npz$"):
        load_graph(nested)
