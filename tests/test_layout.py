"""The source tree's shape (issue #15): no import loop, a planner node that loads only the Alg. 1 / 2
core, and no module over 300 lines."""
import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ha_msgs_py", "ha_perception", "ha_planner", "ha_sim_bridge")
MAX_LINES = 300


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
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # `import a.b.c` of a non-module attribute
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def test_there_is_no_import_loop_among_the_source_modules():
    modules = _modules()
    graph = {name: _imports(name, path, set(modules)) for name, path in modules.items()}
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
    assert not loops, "import loops: " + "; ".join(" -> ".join(loop) for loop in loops)


def test_the_planner_node_loads_only_the_core_and_no_torch():
    code = ("import json, sys; import ha_planner.node; "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('ha_', 'torch')))))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    loaded = json.loads(done.stdout.strip().splitlines()[-1])
    assert not [m for m in loaded if m == "torch" or m.startswith("torch.")]
    for role in ("ha_planner.eval", "ha_planner.baselines", "ha_planner.cli"):
        assert not [m for m in loaded if m == role or m.startswith(role + ".")], role
    assert not [m for m in loaded if m.startswith(("ha_perception", "ha_sim_bridge"))]


def test_no_source_module_is_over_300_lines():
    long = {str(p.relative_to(ROOT)): n for p in _modules().values()
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"
