"""Results name the commit and the command that made them (ha_msgs_py.provenance)."""
import subprocess
from pathlib import Path

import pytest

from ha_msgs_py.provenance import command_line, git_state, provenance

ROOT = Path(__file__).resolve().parents[2]


def test_the_commit_is_the_checkouts_own_head():
    done = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:  # a copy of the tests outside git (mutation testing stages one)
        pytest.skip("the tests do not run from a git checkout")
    head = done.stdout.strip()
    got = provenance(["ha", "eval"])
    assert got["git_commit"] == head and len(head) == 40
    assert isinstance(got["git_dirty"], bool)
    assert got["command"] == "ha eval"


def test_outside_a_git_checkout_there_is_no_commit(tmp_path):
    assert git_state(tmp_path) == (None, None)


def test_dirty_tracks_changes_to_tracked_files(tmp_path):
    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "a.txt").write_text("one")
    git("add", "a.txt")
    git("-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-qm", "one")
    (tmp_path / "b.txt").write_text("untracked files do not count")
    sha, dirty = git_state(tmp_path)
    assert len(sha) == 40 and dirty is False
    (tmp_path / "a.txt").write_text("two")
    git_state.cache_clear()
    assert git_state(tmp_path) == (sha, True)


def test_the_command_is_quoted_and_names_the_program_not_its_install_path(tmp_path, monkeypatch):
    assert command_line(["/opt/venv/bin/ha", "eval", "--env", "a b",
                         "--x=1"]) == "ha eval --env 'a b' --x=1"
    monkeypatch.chdir(tmp_path)
    script = tmp_path / "benchmarks" / "bench.py"
    assert command_line([str(script), "--out", "o"]) == "benchmarks/bench.py --out o"
    assert command_line(["bench.py"]) == "bench.py"
    assert command_line([]) == ""
