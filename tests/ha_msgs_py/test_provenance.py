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


def _repo(path):
    def git(*args):
        subprocess.run(["git", *args], cwd=path, check=True, capture_output=True)

    git("init", "-q")
    return git


def test_a_repository_without_commits_has_no_commit(tmp_path):
    _repo(tmp_path)  # `git rev-parse HEAD` fails there, printing "HEAD" on stdout
    assert git_state(tmp_path) == (None, None)


def test_provenance_names_the_commit_of_the_checkout_it_is_given(tmp_path, monkeypatch):
    git = _repo(tmp_path)
    (tmp_path / "a.txt").write_text("one")
    git("add", "a.txt")
    git("-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-qm", "one")
    sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True,
                         text=True, check=True).stdout.strip()
    got = provenance(["ha", "eval", "--seed", "0"], where=tmp_path)
    assert got == {"git_commit": sha, "git_dirty": False, "command": "ha eval --seed 0"}
    assert isinstance(got["git_commit"], str)
    monkeypatch.setattr("sys.argv", ["/x/bin/ha", "graph", "build"])
    assert provenance(where=tmp_path)["command"] == "ha graph build"
    assert command_line() == "ha graph build"
