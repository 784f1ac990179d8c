"""The `ha` CLI: subcommands exist, bad input exits non-zero with one clear line."""
import subprocess
import sys
from pathlib import Path

HA = [str(Path(sys.executable).with_name("ha"))]


def _ha(*args, cwd=None, timeout=120):
    return subprocess.run(HA + list(args), capture_output=True, text=True, timeout=timeout,
                          cwd=cwd)


def test_help_lists_subcommands():
    import re

    out = _ha("--help")
    assert out.returncode == 0
    listed = re.findall(r"^    (\w+) ", out.stdout, flags=re.M)
    assert listed == ["data", "rollout", "train", "perceive", "graph", "eval", "sweep",
                      "baseline", "demo", "replay", "bag", "view"]
    for cmd in listed:  # each one has its own help
        sub = _ha(cmd, "--help")
        assert sub.returncode == 0 and sub.stdout.startswith(f"usage: ha {cmd}"), cmd
    bad = _ha("nope")
    assert bad.returncode == 2 and "invalid choice: 'nope'" in bad.stderr


def test_rollout_oracle_writes_gif(tmp_path):
    gif = tmp_path / "ep.gif"
    out = _ha("rollout", "--env", "block-rearrange", "--objects", "5", "--gif", str(gif))
    assert out.returncode == 0, out.stderr
    assert "fractional success 1.000" in out.stdout and gif.stat().st_size > 0


def test_bad_input_is_one_line_and_nonzero(tmp_path):
    (tmp_path / "junk.txt").write_text("x")
    out = _ha("data", "generate", "--env", "block-rearrange", "--episodes", "2", "--out",
              str(tmp_path))
    assert out.returncode == 2
    lines = [ln for ln in out.stderr.splitlines()
             if ln.strip() and "argv[0]" not in ln and "pybullet build" not in ln]
    assert len(lines) == 1 and "not an HA dataset" in lines[0]
    out = _ha("rollout", "--env", "no-such-env")
    assert out.returncode == 2 and "unknown env" in out.stderr


def test_demo_the_readme_main_command_runs_the_learned_stack(tmp_path):
    """`ha demo`: three node processes on the shipped checkpoint and graph, a solved episode, a
    GIF."""
    out = _ha("demo", "--objects", "4", "--episodes", "1", "--out", str(tmp_path / "demo"),
              timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "4 objects, dslate entities: mean fractional success 1.00 over 1 episodes" in out.stdout
    assert (tmp_path / "demo" / "block-rearrange-4-objects-dslate.gif").stat().st_size > 0
    logs = sorted(p.name for p in (tmp_path / "demo" / "logs-4").iterdir())
    assert any("perception" in name for name in logs), logs  # perception ran as its own process


def test_baseline_report_writes_the_comparison_with_the_papers_numbers(tmp_path, capsys):
    """`ha baseline report` (its import path broke once in a move: no test ran it)."""
    import json

    from ha_lab.cli import main

    rows = [{"env": "block-rearrange", "method": m, "entities": "oracle", "setting": "complete",
             "objects": n, "mean": 0.5, "se": 0.01, "episodes": 10, "seeds": 2, "horizon": 2.0}
            for m in ("ha", "rand") for n in (4, 5, 6, 7)]
    (tmp_path / "results.json").write_text(json.dumps(rows))
    out = tmp_path / "comparison.md"
    assert main(["baseline", "report", str(tmp_path / "results.json"), "--out", str(out)]) == 0
    text = out.read_text()
    assert "0.94" in text and "0.06" in text  # the paper's Table 1 HA and Rand at 4 objects
    assert "8 rows ->" in capsys.readouterr().out
