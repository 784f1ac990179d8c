"""ha_msgs_py.files: atomic writes (all or nothing, no temporary file left) and versioned JSON."""
import json
import os

import pytest

from ha_msgs_py.files import atomic_write, atomic_write_text, read_versioned_json
from ha_planner.graph_meta import GraphConfig


def test_an_atomic_write_replaces_the_whole_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "a.json"
    assert atomic_write_text(path, "old") == path and path.read_text() == "old"
    seen = []

    def write(tmp):
        seen.append(tmp)
        assert (tmp.parent == path.parent and tmp.name.startswith("a.json.")
                and tmp.name.endswith(".tmp"))
        assert str(os.getpid()) in tmp.name
        tmp.write_text("new")
        assert path.read_text() == "old"  # the target is untouched until the rename

    assert atomic_write(path, write) == path and path.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"] and not seen[0].exists()


def test_a_failed_write_keeps_the_old_file_and_removes_its_temporary(tmp_path):
    path = tmp_path / "a.json"
    atomic_write_text(path, "old")

    def write(tmp):
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="^disk full$"):
        atomic_write(path, write)
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]
    with pytest.raises(KeyboardInterrupt):  # even an interrupt cleans up
        atomic_write(path,
                     lambda tmp: (tmp.write_text("x"), (_ for _ in ()).throw(KeyboardInterrupt)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_versioned_json_names_what_is_wrong(tmp_path):
    kw = {"missing": "no such thing", "wrong_format": "not ours"}
    with pytest.raises(ValueError, match="^no such thing$"):
        read_versioned_json(tmp_path / "none.json", ("x/1",), ValueError, **kw)
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(ValueError, match=f"^{bad} is corrupt: "):
        read_versioned_json(bad, ("x/1",), ValueError, **kw)
    for doc in ([1, 2], {"format": "y/1"}, {"no": "format"}):
        bad.write_text(json.dumps(doc))
        with pytest.raises(ValueError, match="^not ours$"):
            read_versioned_json(bad, ("x/1",), ValueError, **kw)
    bad.write_text(json.dumps({"format": "x/2", "a": 1}))
    assert read_versioned_json(bad, ("x/1", "x/2"), ValueError, **kw) == {"format": "x/2", "a": 1}


def test_graph_config_for_env_takes_table_7_clusters_and_table_6_metrics():
    assert (GraphConfig.for_env("block-rearrange").num_clusters,
            GraphConfig.for_env("block-stack").num_clusters,
            GraphConfig.for_env("tabletop-rearrange").num_clusters) == (30, 47, 45)
    assert GraphConfig.for_env("block-rearrange").metrics == ("cosine", "iou", "cosine")
    assert (GraphConfig.for_env("tabletop-rearrange").metrics
            == ("cosine", "sqeuclidean", "sqeuclidean"))
    # None: keep the default
    cfg = GraphConfig.for_env("block-stack", num_clusters=12, representation=None)
    assert cfg.num_clusters == 12 and cfg.representation == "attn"
    with pytest.raises(ValueError, match="^unknown env 'x'; choose one of block-rearrange, "
                                         "block-stack, tabletop-rearrange, "
                                         "tabletop-rearrange-continuous$"):
        GraphConfig.for_env("x")
