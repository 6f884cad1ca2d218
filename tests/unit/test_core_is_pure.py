"""The control core imports no I/O library (ARCHITECTURE.md, habit 1)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2] / "companion"
CORE = [
    ROOT / "frames.py",
    ROOT / "types.py",
    ROOT / "config.py",
    ROOT / "pipeline.py",
    *sorted((ROOT / "control").glob("*.py")),
    *sorted((ROOT / "planning").glob("*.py")),
    *sorted((ROOT / "estimation").glob("*.py")),
]
FORBIDDEN = {"asyncio", "mavsdk", "zenoh", "socket", "threading", "pymavlink", "subprocess"}


@pytest.mark.parametrize("path", CORE, ids=lambda p: str(p.relative_to(ROOT)))
def test_core_module_does_no_io(path: Path) -> None:
    tree = ast.parse(path.read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            modules = [node.module]
        else:
            continue
        imported |= {m.split(".")[0] for m in modules}
        assert not any(m.startswith("companion.io") for m in modules), (path.name, modules)
    assert not imported & FORBIDDEN, f"{path.name} imports {imported & FORBIDDEN}"


def test_core_list_is_not_empty() -> None:
    assert len(CORE) >= 10
