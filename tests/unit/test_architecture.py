"""The code's shape (issue "A house others can carry on", done-when): no import circle
between modules, the onboard package (``companion``) never imports the test bench
(``sim``) or the benchmarks, no source file over 800 lines and no class over 600.

The import graph is read from the source with :mod:`ast`, every ``import`` counted wherever
it stands (module level, inside a function, under ``typing.TYPE_CHECKING``): a lazy or
type-only import back is still a circle for a reader and for mypy. ``from pkg import name``
is an edge to the module ``pkg.name`` when there is one, else to ``pkg``; relative imports
are resolved against the importing module's package.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("companion", "sim", "benchmarks")
MAX_FILE_LINES = 800
MAX_CLASS_LINES = 600


def module_files() -> dict[str, Path]:
    """Every module of the three packages by dotted name (a package by its ``__init__``)."""
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _base(node: ast.ImportFrom, package: str) -> str:
    """The absolute module a ``from ... import`` names (relative ones resolved)."""
    if not node.level:
        return node.module or ""
    parts = package.split(".")
    if node.level > 1:
        parts = parts[: -(node.level - 1)]
    return ".".join([*parts, node.module] if node.module else parts)


def imports_of(path: Path, module: str, known: set[str]) -> set[str]:
    """The known modules ``module`` (source ``path``) imports, wherever the import stands."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    named: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            named.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = _base(node, package)
            for alias in node.names:
                full = f"{base}.{alias.name}"
                named.add(full if full in known else base)
    return (named & known) - {module}


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules of the three packages it imports."""
    files = module_files()
    known = set(files)
    return {module: imports_of(path, module, known) for module, path in files.items()}


def strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's strongly connected components of ``graph`` (iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[set[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work: list[tuple[str, Iterator[str]]] = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component: set[str] = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                out.append(component)
    return out


def test_the_graph_sees_every_kind_of_import(tmp_path: Path) -> None:
    """Relative, function-level and type-only imports are edges; ``from pkg import sub``
    is an edge to ``pkg.sub``, not to ``pkg``."""
    src = tmp_path / "m.py"
    src.write_text(
        "import typing\n"
        "from . import b\n"
        "from .c import thing\n"
        "if typing.TYPE_CHECKING:\n"
        "    from p.d import D\n"
        "def f() -> None:\n"
        "    import p.e\n"
    )
    known = {"p", "p.a", "p.b", "p.c", "p.d", "p.e"}
    assert imports_of(src, "p.a", known) == {"p.b", "p.c", "p.d", "p.e"}


def test_tarjan_finds_a_circle_and_leaves_a_chain() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert {frozenset(c) for c in strongly_connected(graph)} == {
        frozenset({"a", "b", "c"}),
        frozenset({"d"}),
    }


def test_no_import_circle() -> None:
    circles = [sorted(c) for c in strongly_connected(import_graph()) if len(c) > 1]
    assert not circles, circles


def test_companion_imports_neither_sim_nor_benchmarks() -> None:
    """The service's package stands on its own: ``sim`` and ``benchmarks`` ship in the same
    wheel, but their libraries are extras an onboard install does not have
    (tests/unit/test_install.py)."""
    bad = sorted(
        f"{module} -> {target}"
        for module, targets in import_graph().items()
        if module.split(".")[0] == "companion"
        for target in targets
        if target.split(".")[0] in ("sim", "benchmarks")
    )
    assert not bad, "\n".join(bad)


def test_no_file_over_800_lines() -> None:
    long = sorted(
        f"{path.relative_to(ROOT).as_posix()} ({n} lines)"
        for path in module_files().values()
        if (n := len(path.read_text(encoding="utf-8").splitlines())) > MAX_FILE_LINES
    )
    assert not long, "\n".join(long)


def test_no_class_over_600_lines() -> None:
    big: list[str] = []
    for module, path in module_files().items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and node.end_lineno is not None:
                name = f"{module}.{node.name}"
                n = node.end_lineno - node.lineno + 1
                if n > MAX_CLASS_LINES:
                    big.append(f"{name} ({n} lines)")
    assert not big, "\n".join(big)
