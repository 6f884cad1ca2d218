"""The fidelity table of ``sim.autopilot`` (``sim/autopilot/FIDELITY.md``) names a test for
every rule: each named test must exist, and the table must keep at least 30 rules."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TABLE = ROOT / "sim" / "autopilot" / "FIDELITY.md"
PREFIX = {"u": "tests/unit", "s": "tests/sim", "i": "tests/integration", "f": "tests/faults"}

pytestmark = pytest.mark.unit


def _rows() -> list[tuple[int, list[str]]]:
    rows = []
    for line in TABLE.read_text().splitlines():
        m = re.match(r"\| (\d+) \|", line)
        if m:
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            rows.append((int(m.group(1)), re.findall(r"`([usfi])/([\w/]+\.py)::(\w+)`", cells[-1])))
    return rows


def _functions(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)}


def test_the_table_has_at_least_30_numbered_rules_each_with_a_test() -> None:
    rows = _rows()
    assert len(rows) >= 30
    assert [n for n, _ in rows] == list(range(1, len(rows) + 1))
    for n, tests in rows:
        assert tests, f"rule {n} names no test"


def test_every_test_the_table_names_exists() -> None:
    for n, tests in _rows():
        for kind, file, name in tests:
            path = ROOT / PREFIX[kind] / file
            assert path.is_file(), f"rule {n}: {path} missing"
            assert name in _functions(path), f"rule {n}: {file}::{name} missing"


def test_the_version_table_rows_each_name_tests_that_exist() -> None:
    """The section "v1.15 and v1.18": rows V1, V2, ... in order, each naming a test."""
    rows = []
    for line in TABLE.read_text().splitlines():
        m = re.match(r"\| V(\d+) \|", line)
        if m:
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            rows.append((int(m.group(1)), re.findall(r"`([usfi])/([\w/]+\.py)::(\w+)`", cells[-1])))
    assert [n for n, _ in rows] == list(range(1, len(rows) + 1)) and len(rows) >= 10
    for n, tests in rows:
        assert tests, f"rule V{n} names no test"
        for kind, file, name in tests:
            path = ROOT / PREFIX[kind] / file
            assert path.is_file() and name in _functions(path), f"rule V{n}: {file}::{name}"
