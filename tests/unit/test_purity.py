"""The layers (DESIGN §2, docs/architecture.md): pure modules import no socket, clock, thread, event loop or
file system; the import graph of ``mavform`` and ``sitl`` has no cycle; ``mavform`` does not import ``sitl`` (but for
its command line, which composes both)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SUPERVISOR_MACHINE = ["machine", "receive", "run", "followers", "samples", "outbox", "publish", "state",
                      "echoes", "fleet_events", "linkhealth"]
PURE = sorted({*ROOT.glob("mavform/core/**/*.py"), *ROOT.glob("mavform/link/*.py"), *ROOT.glob("mavform/plant/*.py"),
               *(ROOT / f"mavform/supervisor/{m}.py" for m in SUPERVISOR_MACHINE),
               *(ROOT / f"sitl/{m}.py" for m in ("autopilot", "vehicle", "vehicle_data", "fleet_model", "params",
                                                 "telemetry", "guidance")),
               ROOT / "mavform/frames.py", ROOT / "mavform/metrics.py", ROOT / "mavform/reproduce.py"})
IO = {"asyncio", "socket", "time", "threading", "selectors", "subprocess", "datetime", "os", "pathlib", "shutil",
      "tempfile", "io", "signal"}


def imported_modules(tree: ast.AST) -> list[str]:
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.append(node.module)
    return names


@pytest.mark.parametrize("path", [p for p in PURE if p.exists()], ids=lambda p: str(p.relative_to(ROOT)))
def test_pure_module_does_no_io(path):
    tree = ast.parse(path.read_text())
    for name in imported_modules(tree):
        assert name.split(".")[0] not in IO, f"{path.name} imports {name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            assert node.func.id not in ("open", "print", "input"), f"{path.name}:{node.lineno} calls {node.func.id}"


def test_the_boundary_test_can_fail(tmp_path):
    for text in ("import time\n", "from pathlib import Path\n", "x = open('f')\n"):
        bad = tmp_path / "bad.py"
        bad.write_text(text)
        with pytest.raises(AssertionError):
            test_pure_module_does_no_io(bad)


# -- the import graph ------------------------------------------------------------------------------------

def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (``from pkg import sub`` of a submodule is an edge to ``pkg.sub``)."""
    files = [p for pkg in ("mavform", "sitl") for p in (ROOT / pkg).rglob("*.py")]
    modules = {module_name(p) for p in files}

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for p in files:
        me, edges = module_name(p), set()
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Import):
                edges |= {resolve(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                edges |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else resolve(node.module)
                          for a in node.names}
        graph[me] = edges - {None, me}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for w in sorted(graph.get(u, ())):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state and (c := visit(w)):
                return c
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(graph):
        if u not in state and (c := visit(u)):
            return c
    return None


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, " -> ".join(cycle)


def test_the_cycle_finder_can_fail():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_mavform_does_not_import_sitl():
    """Only the command line (``mavform demo`` flies a fleet beside the supervisor) composes the two packages."""
    bad = {m: sorted(e for e in edges if e.split(".")[0] == "sitl")
           for m, edges in import_graph().items() if m.split(".")[0] == "mavform" and not m.startswith("mavform.cli")}
    assert not {m: e for m, e in bad.items() if e}
