"""The README's layout table names every source module and folder (issue 21, item 8).

Each ``.py`` module of ``companion/``, ``sim/`` and ``benchmarks/`` (but ``__init__.py``) and
each folder of the tree must be named in the table of "## Layout": by its full path
anywhere in the table, or by its own name in the row whose first cell is its folder (the
``companion/io/`` row may say ``mocap.py``; the ``config/`` row may say ``zenoh/``). A module
added without a word in the table fails here.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
#: folders that are no part of the project's layout (the tests have their own README section)
NOT_LAYOUT = ("tests/", ".ci/", "sim/models/")


def _table() -> tuple[set[str], dict[str, set[str]]]:
    """Every path the table names, and per row folder the names it mentions."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("\n## Layout\n", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| `")]
    assert len(rows) > 10, rows
    named: set[str] = set()
    by_folder: dict[str, set[str]] = {}
    for row in rows:
        first = re.findall(r"`([^`]+)`", row.split("|")[1])[0]
        folder = first if first.endswith("/") else first.rsplit("/", 1)[0] + "/"
        if "/" not in first:
            folder = ""
        for tok in re.findall(r"`([^`]+)`", row):
            for part in re.split(r"[ ,+]+", tok):
                named.add(part)
                by_folder.setdefault(folder, set()).add(part.rstrip("/").rsplit("/", 1)[-1])
    return named, by_folder


def _tracked() -> list[str]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True)
    return out.stdout.split()


def _is_named(path: str, named: set[str], by_folder: dict[str, set[str]]) -> bool:
    parent, _, name = path.rstrip("/").rpartition("/")
    if path in named or path in by_folder:  # named, or the folder of a row
        return True
    return name in by_folder.get(parent + "/" if parent else "", set())


def test_every_source_module_is_in_the_layout_table() -> None:
    named, by_folder = _table()
    modules = [
        f
        for f in _tracked()
        if f.startswith(("companion/", "sim/", "benchmarks/"))
        and f.endswith(".py")
        and not f.endswith("__init__.py")
    ]
    assert len(modules) > 50
    missing = [f for f in modules if not _is_named(f, named, by_folder)]
    assert not missing, "modules the README's layout table does not name: " + ", ".join(missing)


def test_every_folder_is_in_the_layout_table() -> None:
    named, by_folder = _table()
    folders = sorted(
        {f.rsplit("/", 1)[0] + "/" for f in _tracked() if "/" in f and not f.startswith(NOT_LAYOUT)}
    )
    # each folder down to two levels (config/zenoh/, sim/autopilot/, benchmarks/results/)
    folders = [d for d in folders if d.count("/") <= 2]
    assert "companion/io/" in folders and "systemd/" in folders
    missing = [d for d in folders if not _is_named(d, named, by_folder)]
    assert not missing, "folders the README's layout table does not name: " + ", ".join(missing)
