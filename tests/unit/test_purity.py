"""The sans-I/O boundary (DESIGN §2): pure modules import no socket, clock, thread or event loop."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SITL_EDGES = {"__init__.py", "fleet.py", "cli.py"}      # the asyncio edge and the command line
PURE = sorted([*ROOT.glob("mavform/core/*.py"), *ROOT.glob("mavform/link/*.py"), *ROOT.glob("mavform/plant/*.py"),
               *(p for p in ROOT.glob("sitl/*.py") if p.name not in SITL_EDGES), ROOT / "mavform/frames.py",
               ROOT / "mavform/metrics.py", ROOT / "mavform/reproduce.py"])
FORBIDDEN = {"asyncio", "socket", "time", "threading", "selectors", "subprocess", "datetime"}


@pytest.mark.parametrize("path", [p for p in PURE if p.exists()], ids=lambda p: str(p.relative_to(ROOT)))
def test_pure_module_imports_no_io(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        for name in names:
            assert name.split(".")[0] not in FORBIDDEN, f"{path.name} imports {name}"


def test_the_boundary_test_can_fail(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import time\n")
    with pytest.raises(AssertionError):
        test_pure_module_imports_no_io(bad)
