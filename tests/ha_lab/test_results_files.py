"""Committed results, benchmark and shipped-data files name paths relative to the repository
root."""
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: an absolute path into a home, a temp folder or a build machine's work tree (docs may name
#: /opt/ros)
MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:work|tmp|home|root|Users|mnt|var/folders)/[\w.+-]")
TEXT = (".json", ".md", ".csv", ".txt", ".log", ".yaml", ".yml", ".toml")


def _tracked() -> list[Path]:
    done = subprocess.run(["git", "ls-files", "results", "benchmarks/results", "src", "docs",
                           "README.md"],
                          cwd=ROOT, capture_output=True, text=True, check=True)
    return [ROOT / p for p in done.stdout.splitlines() if p.endswith(TEXT)]


def test_the_pattern_finds_machine_paths_and_leaves_relative_ones():
    assert (MACHINE_PATH.search('"graph": "/work/main/src/x"')
            and MACHINE_PATH.search("see /tmp/run1/log"))
    assert not MACHINE_PATH.search('"graph": "src/ha_planner/ha_planner/data/graphs/x"')
    assert not MACHINE_PATH.search("results/oracle/block-rearrange/table.md and a/tmp/b")


def test_no_committed_text_file_holds_a_machine_path():
    files = _tracked()
    # the results tree, the benchmarks' results and the shipped data's notes
    assert len(files) > 50
    bad = []
    for f in files:
        for n, line in enumerate(f.read_text(errors="replace").splitlines(), 1):
            if MACHINE_PATH.search(line):
                bad.append(f"{f.relative_to(ROOT)}:{n}: {line.strip()[:120]}")
    assert not bad, "\n".join(bad[:20])


def test_the_readme_and_results_tables_are_what_the_generator_writes_from_the_results():
    from ha_lab.reports import tables

    assert tables.main(["--check", "--root",
                        str(ROOT)]) == 0, "run `.venv/bin/python -m ha_lab.reports.tables`"
    readme = (ROOT / "README.md").read_text()
    assert readme.count(tables.BEGIN) == 1 and readme.count(tables.END) == 1


def test_protocol_rows_carry_the_paper_and_extension_rows_do_not(tmp_path):
    import json

    from ha_lab.reports import tables

    base = {"env": "block-stack", "setting": "complete", "episodes": 10, "seeds": 2,
            "horizon": 2.0, "wall_s": 1.0, "se": 0.01, "action_noise": 0.0}
    rows = [base
            | {"method": "ha", "entities": "dslate", "preset": "paper", "objects": n, "mean": 0.5,
               "newly_satisfied": 0.6} for n in (4, 7)]
    rows += [base | {"method": "ha", "entities": "oracle", "preset": "extended", "objects": 4,
                     "mean": 0.9}]
    # a pixel policy
    rows += [base | {"method": "bc", "entities": "oracle", "objects": 4, "mean": 0.2}]
    rows += [base
             | {"method": "ha", "entities": "dslate", "preset": "paper", "objects": 4, "mean": 0.1,
                "action_noise": 0.02}]  # a noise run is neither table's row
    out = tmp_path / "results" / "dslate" / "block-stack"
    out.mkdir(parents=True)
    (out / "results.json").write_text(json.dumps(rows))
    text = tables.render(tmp_path)
    # Table 2 of the paper: HA 0.58 at 4 objects and 0.24 at 7, BC 0.21 at 4
    ha = ("| HA, dSLATE-cpu + identity and track terms | 0.50 ± 0.01 (0.58) | – | – | 0.50 ± 0.01 "
          "(0.24) | 10 x 2 |")
    assert ha + " 0.60 / – / – / 0.60 |" in text
    assert "| BC, pixels | 0.20 ± 0.01 (0.21) | – | – | – | 10 x 2 | – / – / – / – |" in text
    assert ("| HA + extensions (not in the paper), oracle entities | 0.90 ± 0.01 | – | – | – | "
            "– | – | 10 x 2 |") in text
    assert "0.10 ±" not in text and "block-rearrange" not in text


def test_the_paper_losses_row_sits_beside_the_shipped_filter_with_the_papers_figure(tmp_path):
    import json

    from ha_lab.reports import tables

    base = {"env": "block-rearrange", "method": "ha", "entities": "dslate", "setting": "complete",
            "preset": "paper",
            "episodes": 10, "seeds": 2, "horizon": 2.0, "wall_s": 1.0, "se": 0.01,
            "action_noise": 0.0, "objects": 4}
    out = tmp_path / "results" / "dslate" / "paper-losses"
    out.mkdir(parents=True)
    shipped = tmp_path / "results" / "dslate" / "block-rearrange"
    shipped.mkdir(parents=True)
    (shipped / "results.json").write_text(json.dumps([base | {"mean": 0.9}]))
    paper = base | {"mean": 0.8, "variant": "graph=block-rearrange-dslate-paper-losses"}
    (out / "results.json").write_text(json.dumps([paper]))
    lines = tables.render(tmp_path).splitlines()
    first = lines.index("| HA, dSLATE-cpu + identity and track terms | 0.90 ± 0.01 (0.94) | – | – "
                        "| – | 10 x 2 |")
    assert lines[first + 1] == ("| HA, dSLATE-cpu, the paper's losses only | 0.80 ± 0.01 (0.94) | "
                                "– | – | – | 10 x 2 |")
    # each env's row names its own graph; another env's graph name does not match
    stack = base | {"env": "block-stack", "mean": 0.7,
                    "variant": "graph=block-stack-dslate-paper-losses"}
    stray = stack | {"objects": 7, "variant": "graph=block-rearrange-dslate-paper-losses"}
    (out / "results.json").write_text(json.dumps([paper, stack, stray]))
    lines = tables.render(tmp_path).splitlines()
    stack_table = lines[lines.index("#### block-stack: the paper's protocol (paper in brackets)"):]
    assert ("| HA, dSLATE-cpu, the paper's losses only | 0.70 ± 0.01 (0.58) | – | – | – | 10 x 2 "
            "|") in stack_table


def test_only_the_extension_tables_have_8_and_10_object_columns(tmp_path):
    import json

    from ha_lab.reports import tables

    base = {"env": "block-stack", "method": "ha", "setting": "complete", "episodes": 10,
            "seeds": 2, "horizon": 2.0, "wall_s": 1.0, "se": 0.01, "action_noise": 0.0}
    rows = [base | {"entities": "dslate", "preset": pre, "objects": n, "mean": m}
            for pre, m in (("paper", 0.5), ("extended", 0.8)) for n in (4, 10)]
    out = tmp_path / "results" / "dslate" / "block-stack"
    out.mkdir(parents=True)
    (out / "results.json").write_text(json.dumps(rows))
    lines = tables.render(tmp_path).splitlines()
    protocol = lines.index("#### block-stack: the paper's protocol (paper in brackets)")
    extensions = lines.index("#### block-stack: upper bounds and extensions (not in the paper's "
                             "tables)")
    # the paper's counts only: the 10-object paper-preset row is left out
    assert lines[protocol + 4] == ("|  | 4 objects | 5 objects | 6 objects | 7 objects | "
                                   "episodes x seeds |")
    assert lines[protocol + 6] == ("| HA, dSLATE-cpu + identity and track terms | 0.50 ± 0.01 "
                                   "(0.58) | – | – | – | 10 x 2 |")
    assert lines[extensions + 2] == ("|  | 4 objects | 5 objects | 6 objects | 7 objects | "
                                     "8 objects | 10 objects | episodes x seeds |")
    assert lines[extensions + 4] == ("| HA + extensions (not in the paper), dSLATE-cpu + identity "
                                     "and track terms | 0.80 ± 0.01 | – | – | – | – | "
                                     "0.80 ± 0.01 | 10 x 2 |")
    assert "0.50 ± 0.01 |" not in "\n".join(lines[protocol:extensions])
