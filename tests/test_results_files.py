"""Committed results, benchmark and shipped-data files name paths relative to the repository root."""
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: an absolute path into a home, a temp folder or a build machine's work tree (docs may name /opt/ros)
MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:work|tmp|home|root|Users|mnt|var/folders)/[\w.+-]")
TEXT = (".json", ".md", ".csv", ".txt", ".log", ".yaml", ".yml", ".toml")


def _tracked() -> list[Path]:
    done = subprocess.run(["git", "ls-files", "results", "benchmarks/results", "src", "docs", "README.md"],
                          cwd=ROOT, capture_output=True, text=True, check=True)
    return [ROOT / p for p in done.stdout.splitlines() if p.endswith(TEXT)]


def test_the_pattern_finds_machine_paths_and_leaves_relative_ones():
    assert MACHINE_PATH.search('"graph": "/work/main/src/x"') and MACHINE_PATH.search("see /tmp/run1/log")
    assert not MACHINE_PATH.search('"graph": "src/ha_planner/ha_planner/data/graphs/x"')
    assert not MACHINE_PATH.search("results/oracle/block-rearrange/table.md and a/tmp/b")


def test_no_committed_text_file_holds_a_machine_path():
    files = _tracked()
    assert len(files) > 50  # the results tree, the benchmarks' results and the shipped data's notes
    bad = []
    for f in files:
        for n, line in enumerate(f.read_text(errors="replace").splitlines(), 1):
            if MACHINE_PATH.search(line):
                bad.append(f"{f.relative_to(ROOT)}:{n}: {line.strip()[:120]}")
    assert not bad, "\n".join(bad[:20])
