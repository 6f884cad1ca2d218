"""The control core imports no I/O library (docs/architecture.md, habit 1), and neither do the
service's pure parts: its settings, the flight director and what it is built from, and the
PX4 boundary."""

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
    ROOT / "section.py",
    ROOT / "params.py",
    ROOT / "keyexpr.py",
    ROOT / "pipeline.py",
    *sorted((ROOT / "control").glob("*.py")),
    *sorted((ROOT / "planning").glob("*.py")),
    *sorted((ROOT / "estimation").glob("*.py")),
]
FORBIDDEN = {"asyncio", "mavsdk", "zenoh", "socket", "threading", "pymavlink", "subprocess"}


#: pure modules outside the core: they may use pure modules of companion.io (the CDR
#: codec's limits, the command grammar, the PX4 boundary) but must not reach an I/O library
#: through any of the project's modules they import
SETTINGS = [
    ROOT / "mocap_config.py",
    ROOT / "io" / "px4.py",
    ROOT / "io" / "px4link" / "protocol.py",
    ROOT / "io" / "px4link" / "zenoh_map.py",
    ROOT / "io" / "grammar.py",
    ROOT / "records.py",
    *sorted((ROOT / "service" / "director").glob("*.py")),
    *(
        ROOT / "service" / f"{name}.py"
        for name in (
            "config",
            "settings",
            "safety_settings",
            "safety",
            "lifecycle",
            "mission",
            "events",
            "inputs",
            "stream",
            "flight",
            "commands",
            "status",
        )
    ),
]


def _imports(path: Path) -> list[str]:
    """Modules ``path`` imports (``from a import b`` gives ``a`` and ``a.b``)."""
    modules: list[str] = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            modules += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            modules += [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
    return modules


def _source(module: str) -> Path | None:
    """The project file of ``module``, if it is one of the project's modules."""
    base = ROOT.parent / module.replace(".", "/")
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


@pytest.mark.parametrize("path", CORE, ids=lambda p: str(p.relative_to(ROOT)))
def test_core_module_does_no_io(path: Path) -> None:
    modules = _imports(path)
    assert not any(m.startswith("companion.io") for m in modules), (path.name, modules)
    imported = {m.split(".")[0] for m in modules}
    assert not imported & FORBIDDEN, f"{path.name} imports {imported & FORBIDDEN}"


def _reach(path: Path) -> set[Path]:
    """``path`` and every project module it imports, transitively; asserts that none of
    them imports an I/O library."""
    seen: set[Path] = set()
    todo = [path]
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        for module in _imports(current):
            top = module.split(".")[0]
            assert top not in FORBIDDEN, f"{path.name} reaches {module} through {current.name}"
            source = _source(module)
            if source is not None:
                todo.append(source)
    return seen


@pytest.mark.parametrize("path", SETTINGS, ids=lambda p: str(p.relative_to(ROOT)))
def test_pure_parts_of_the_service_reach_no_io_library(path: Path) -> None:
    """Follows the project's own imports transitively (a settings module that imports
    ``companion.io.mocap`` would pull in Zenoh)."""
    _reach(path)


def test_the_walk_follows_the_projects_imports() -> None:
    reached = _reach(ROOT / "service" / "flight.py")
    assert ROOT / "estimation" / "inertial.py" in reached and len(reached) > 20


def test_core_list_is_not_empty() -> None:
    assert len(CORE) >= 10
