"""Mutation testing of the core modules: run by hand, never in CI.

    .venv/bin/pip install -r benchmarks/requirements-mutation.txt
    .venv/bin/python benchmarks/mutation.py            # hours on 2 cores; stop and rerun to resume

mutmut changes one operator, constant or call at a time in each module below and runs the tests
that cover the changed function; a mutant is *killed* when a test fails. The packages are staged
flat under ``out/mutation/src/<pkg>`` (mutmut names modules after their path under ``src/``),
with ``tests/`` and ``scripts/`` beside them. Rerunning reuses mutmut's results for functions
whose source did not change, so a killed job resumes.

The summary goes to ``benchmarks/results/mutation.{md,json}``: killed / timeout / survived / no
tests per module, and every survivor with its diff. Survivors judged equivalent (no input can
tell them apart from the original) are listed in ``benchmarks/mutation_equivalent.json`` with
the reason; the score is (killed + timeout) / (mutants checked - equivalent).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from ha_msgs_py.fields import doc_summary
from ha_msgs_py.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ha_lab", "ha_msgs_py", "ha_perception", "ha_planner", "ha_sim_bridge")

# The core modules and their input handling (issue: env base and rules, graph build, control,
# codecs, dataset writer, checkpoint loader, the three nodes).
MODULES = (
    "ha_sim_bridge/envs/base.py",
    "ha_sim_bridge/envs/task.py",
    "ha_sim_bridge/envs/block_rearrange.py",
    "ha_sim_bridge/envs/block_stack.py",
    "ha_sim_bridge/envs/stack_world.py",
    "ha_sim_bridge/envs/tabletop.py",
    "ha_planner/build.py",
    "ha_planner/grouped.py",
    "ha_planner/control.py",
    "ha_msgs_py/codecs.py",
    "ha_msgs_py/entities_info.py",
    "ha_msgs_py/files.py",
    "ha_msgs_py/fields.py",
    "ha_msgs_py/envs.py",
    "ha_msgs_py/provenance.py",
    "ha_sim_bridge/dataset.py",
    "ha_perception/checkpoint.py",
    "ha_perception/mailbox.py",
    "ha_perception/node.py",
    "ha_planner/graph_meta.py",
    "ha_planner/graph_files.py",
    "ha_planner/session.py",
    "ha_planner/node.py",
    "ha_planner/node_params.py",
    "ha_sim_bridge/node.py",
)
# mutmut runs, for each mutant, only the tests that execute the mutated function: every test file
# but these (the colcon build, training, DDP, whole-stack episodes and the CLI / harness smoke
# tests take minutes each, and the behaviour they check is covered by the faster files). A
# directory rather than a list of files, so that a new test file does not change mutmut's
# configuration (which resets it).
SLOW_TESTS = (
    "integration/test_ament_layout.py", "integration/test_layout.py", "ha_lab",
    "ha_perception/test_perception_ddp.py", "ha_perception/test_perception_device.py",
    "ha_perception/test_perception_metrics.py", "ha_perception/test_perception_model.py",
    "ha_perception/test_perception_spatial.py", "ha_perception/test_perception_train.py",
)
EQUIVALENT = ROOT / "benchmarks" / "mutation_equivalent.json"


def stage(work: Path) -> None:
    """Copy the packages flat under work/src and the tests beside them (mutmut keeps results)."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for pkg in PACKAGES:
        dst = work / "src" / pkg
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(ROOT / "src" / pkg / pkg, dst, ignore=ignore)
    for folder in ("tests", "scripts"):
        if (work / folder).exists():
            shutil.rmtree(work / folder)
        shutil.copytree(ROOT / folder, work / folder, ignore=ignore)
    selection = ["tests", *(f"--ignore=tests/{t}" for t in SLOW_TESTS)]
    lines = ["[tool.mutmut]", 'source_paths = ["src/"]', 'also_copy = ["scripts/"]',
             "only_mutate = [" + ", ".join(f'"src/{m}"' for m in MODULES) + "]",
             "pytest_add_cli_args_test_selection = " + json.dumps(selection),
             'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q"]',
             # the node tests start DDS threads: fork each mutant from a server that never ran a
             # test
             'process_isolation = "forkserver"',
             "timeout_multiplier = 3.0", "timeout_constant = 2.0", ""]
    (work / "pyproject.toml").write_text("\n".join(lines))


def read_results(work: Path) -> dict[str, dict[str, str]]:
    """module path -> {mutant name: status} from mutmut's per-file .meta files."""
    from mutmut.stats import status_by_exit_code

    out = {}
    for module in MODULES:
        meta = work / "mutants" / "src" / (module + ".meta")
        if not meta.exists():
            raise SystemExit(f"{meta}: missing; did `mutmut run` finish?")
        codes = json.loads(meta.read_text())["exit_code_by_key"]
        out[module] = {name: status_by_exit_code[code] for name, code in sorted(codes.items())}
    return out


def diff_of(work: Path, name: str, env: dict) -> str:
    done = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=work, env=env,
                          capture_output=True, text=True, timeout=120)
    lines = [ln for ln in done.stdout.splitlines()
             if ln.startswith(("-", "+")) and not ln.startswith(("---", "+++"))]
    return "\n".join(lines)


STATUSES = ("killed", "timeout", "survived", "no tests", "not checked", "other")


def summarise(results: dict[str, dict[str, str]], equivalent: dict[str, str],
              diffs: dict[str, str]) -> dict:
    """Counts per module; the score is over the checked mutants that are not equivalent."""
    rows, survivors, seen = [], [], set()
    for module, statuses in results.items():
        count = dict.fromkeys(STATUSES, 0)
        eq = 0
        for name, status in statuses.items():
            if status in ("survived", "no tests") and name in equivalent:
                eq += 1
                seen.add(name)
                continue
            count[status if status in count else "other"] += 1
            if status in ("survived", "no tests"):
                survivors.append({"mutant": name, "status": status, "diff": diffs.get(name, "")})
        rows.append({"module": f"src/{module.split('/')[0]}/{module}", "mutants": len(statuses),
                     **count, "equivalent": eq, "score": _score(count)})
    total = {k: sum(r[k] for r in rows) for k in ("mutants", *STATUSES, "equivalent")}
    total["score"] = _score(total)
    total["score_without_timeouts"] = _score(total, timeouts_detected=False)
    return {"rows": rows, "total": total, "survivors": survivors,
            "equivalent": [{"mutant": k, "reason": v, "diff": diffs.get(k, "")}
                           for k, v in sorted(equivalent.items()) if k in seen]}


def _score(count: dict, timeouts_detected: bool = True) -> float:
    """(killed [+ timeout]) / checked non-equivalent mutants."""
    detected = count["killed"] + (count["timeout"] if timeouts_detected else 0)
    judged = (count["killed"] + count["timeout"] + count["survived"] + count["no tests"]
              + count["other"])
    return round(detected / judged, 4) if judged else 0.0


def write_markdown(summary: dict, path: Path) -> None:
    t = summary["total"]
    out = ["# Mutation testing of the core modules", "",
           "Written by `benchmarks/mutation.py` (mutmut 3.10; run by hand, not in CI). Score = "
           "(killed + timeout)",
           "/ (mutants checked - equivalent); \"no tests\": no selected test runs that function; "
           "\"not checked\":",
           "the run was stopped before mutmut reached the mutant (it runs the mutants with the "
           "cheapest tests",
           "first, so these are the ones whose covering tests take longest).", "",
           "| module | mutants | killed | timeout | survived | no tests | other | not checked | "
           "equivalent | score "
           "| score, timeouts as survivors |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in [*summary["rows"], {"module": "all", **t}]:
        name = "**all**" if r["module"] == "all" else f"`{r['module']}`"
        out.append(f"| {name} | {r['mutants']} | {r['killed']} | {r['timeout']} | {r['survived']} "
                   f"| {r['no tests']} "
                   f"| {r['other']} | {r['not checked']} | {r['equivalent']} | {r['score']:.1%} "
                   f"| {_score(r, timeouts_detected=False):.1%} |")
    out += ["", "\"other\": the mutant crashed the test process (a segfault). Counting a timeout "
                "as a survivor",
            "instead (mutmut's limit is 6x the covering tests' recorded time + 12 s of CPU, and "
            "the recorded time",
            f"leaves out fixture set-up), the score is {t['score_without_timeouts']:.1%}. Most "
            f"timeouts are in the",
            "nodes and their codecs: the mutant makes a node refuse or fail on its input, so it "
            "never publishes,",
            "and an in-process ROS test spins waiting for that message until the CPU limit ends "
            "it.", "", "## Surviving mutants judged equivalent", ""]
    for e in summary["equivalent"]:
        out += [f"- `{e['mutant']}`: {e['reason']}", "", "```diff", e["diff"], "```", ""]
    out += ["## Other survivors", ""]
    for s in summary["survivors"]:
        out += [f"- `{s['mutant']}` ({s['status']})", "", "```diff", s["diff"], "```", ""]
    path.write_text("\n".join(out) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=doc_summary(__doc__))
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "mutation", help="staging folder")
    ap.add_argument("--max-children", type=int, default=2)
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results" / "mutation")
    ap.add_argument("--report-only", action="store_true",
                    help="summarise the last run, run nothing")
    args = ap.parse_args(argv)
    try:
        import mutmut  # noqa: F401
    except ImportError:
        print("mutmut is not installed: .venv/bin/pip install -r "
              "benchmarks/requirements-mutation.txt", file=sys.stderr)
        return 2
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"),
               ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", "77"), OMP_NUM_THREADS="1")
    args.work.mkdir(parents=True, exist_ok=True)
    if not args.report_only:
        stage(args.work)
        done = subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children",
                               str(args.max_children)],
                              cwd=args.work, env=env)
        if done.returncode != 0:
            print(f"mutmut run exited {done.returncode}", file=sys.stderr)
            return done.returncode
    equivalent = json.loads(EQUIVALENT.read_text()) if EQUIVALENT.exists() else {}
    results = read_results(args.work)
    names = [n for st in results.values() for n, s in st.items() if s in ("survived", "no tests")]
    diffs = {n: diff_of(args.work, n, env) for n in names}
    summary = summarise(results, equivalent, diffs)
    args.results.parent.mkdir(parents=True, exist_ok=True)
    summary["provenance"] = provenance()
    args.results.with_suffix(".json").write_text(json.dumps(summary, indent=1) + "\n")
    write_markdown(summary, args.results.with_suffix(".md"))
    t = summary["total"]
    checked = t["mutants"] - t["not checked"] - t["equivalent"]
    print(f"{t['killed'] + t['timeout']} of {checked} checked, non-equivalent mutants detected: "
          f"{t['score']:.1%} "
          f"({t['not checked']} not checked)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
