"""The source tree's shape: no import loop between modules or between folders, every package
declaring the project packages it imports, a planner package that holds the Alg. 1 / 2 core and
its node alone (no torch, simulator or lab), and a perception node and API without the simulator.
Where code lives is decided by what it does, not by line counts (docs/ARCHITECTURE.md, "Where
code lives")."""
import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("ha_lab", "ha_msgs_py", "ha_perception", "ha_planner", "ha_sim_bridge")
#: what a robot that runs the planner node alone must not need
NOT_FOR_THE_PLANNER = ("torch", "pybullet", "mujoco", "ha_perception", "ha_sim_bridge", "ha_lab")


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every .py under src/<pkg>/<pkg>/."""
    out = {}
    for pkg in PACKAGES:
        base = ROOT / "src" / pkg
        for path in sorted((base / pkg).rglob("*.py")):
            parts = list(path.relative_to(base).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules ``name`` imports anywhere in its body (lazy imports included)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # `import a.b.c` of a non-module attribute
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def _loops(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every back edge found by a depth-first walk, as the loop it closes."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    loops = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                loops.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [])
    return loops


def _folder(name: str, path: Path) -> str:
    """The dotted folder (package) a module lives in: ``ha_lab.eval`` for
    ``ha_lab.eval.harness``."""
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def test_there_is_no_import_loop_among_the_source_modules():
    modules = _modules()
    graph = {name: _imports(name, path, set(modules)) for name, path in modules.items()}
    loops = _loops(graph)
    assert not loops, "import loops: " + "; ".join(" -> ".join(loop) for loop in loops)


def test_there_is_no_import_loop_among_the_source_folders():
    modules = _modules()
    folders: dict[str, set[str]] = {}
    for name, path in modules.items():
        mine = _folder(name, path)
        targets = {_folder(t, modules[t]) for t in _imports(name, path, set(modules))}
        folders.setdefault(mine, set()).update(targets - {mine})
    loops = _loops(folders)
    assert not loops, "folder import loops: " + "; ".join(" -> ".join(loop) for loop in loops)


def test_the_loop_finder_finds_a_loop_between_folders():
    assert _loops({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert _loops({"a": {"b"}, "b": set(), "c": {"a", "b"}}) == []


def _declared(package: str) -> set[str]:
    """The packages ``package``'s package.xml depends on."""
    import xml.etree.ElementTree as ET

    xml = ET.parse(ROOT / "src" / package / "package.xml").getroot()
    return {e.text for e in xml if e.tag.endswith("depend")}


def test_every_package_declares_the_project_packages_it_imports():
    """An arrow between packages is a dependency of package.xml (ament resolves them in that
    order); ha_perception's on ha_sim_bridge is its training's (datasets, ground truth)."""
    modules = _modules()
    undeclared = set()
    for name, path in modules.items():
        package = name.split(".")[0]
        used = {t.split(".")[0] for t in _imports(name, path, set(modules))} - {package}
        undeclared |= {(package, u) for u in used if u not in _declared(package)}
    assert not undeclared, sorted(undeclared)
    assert "ha_sim_bridge" in _declared("ha_perception")


def _loaded_by(modules: str) -> list[str]:
    """The ha_* and torch modules a fresh interpreter holds once it imported ``modules``."""
    code = (f"import json, sys; import {modules}; "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('ha_', 'torch')))))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_perception_node_and_api_load_no_simulator_and_no_training():
    """The declared dependency on ha_sim_bridge is training's: the node and the API that control
    runs do not import it (nor perception's training/, nor the lab)."""
    loaded = _loaded_by("ha_perception.node, ha_perception.api")
    assert "ha_perception.api" in loaded
    assert not [m for m in loaded if m.startswith(("ha_sim_bridge", "ha_lab", "ha_planner",
                                                  "ha_perception.training"))], loaded


def test_the_planner_package_imports_no_torch_simulator_or_lab():
    modules = _modules()
    own = {n: p for n, p in modules.items() if n.startswith("ha_planner")}
    bad = []
    for name, path in own.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""]
                     if isinstance(node, ast.ImportFrom) and not node.level else [])
            bad += [f"{name}: {n}" for n in names if n.split(".")[0] in NOT_FOR_THE_PLANNER]
    assert not bad, bad


def test_the_planner_package_declares_no_torch_simulator_or_lab_dependency():
    import xml.etree.ElementTree as ET

    xml = ET.parse(ROOT / "src" / "ha_planner" / "package.xml").getroot()
    declared = [e.text for e in xml if e.tag.endswith("depend")]
    assert "ha_msgs_py" in declared and "rclpy" in declared
    assert not [d for d in declared if any(x in d for x in NOT_FOR_THE_PLANNER)], declared
    setup = ast.parse((ROOT / "src" / "ha_planner" / "setup.py").read_text())
    requires = [kw.value for node in ast.walk(setup) if isinstance(node, ast.Call)
                for kw in node.keywords if kw.arg == "install_requires"]
    assert len(requires) == 1
    listed = [c.value for c in requires[0].elts]
    assert {"numpy", "scipy"} <= set(listed)
    assert not [d for d in listed if any(x in d for x in NOT_FOR_THE_PLANNER)], listed


def test_the_planner_node_loads_only_the_core_and_no_torch():
    loaded = _loaded_by("ha_planner.node")
    assert not [m for m in loaded if m == "torch" or m.startswith("torch.")]
    assert not [m for m in loaded if m.startswith(("ha_perception", "ha_sim_bridge", "ha_lab"))]

