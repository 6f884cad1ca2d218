"""Every document the project cites is in the repository (issue 21, "the project carries its
own docs"): a user who clones it meets no dangling reference.

A citation is any ``name.md`` (with or without a folder) in the tracked source, config and
Markdown files. It resolves when the path exists in the repository from its root or from
the citing file's folder, or, a bare name, when a tracked file has that name. The few
documents of other projects the code cites by their own paths are listed in
:data:`EXTERNAL` with whose they are; the output file ``companion report`` writes is not a
citation. ``docs/paper.md`` citations of an equation or a section must name one the file
has.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
CITED = re.compile(r"[A-Za-z0-9_./-]*[A-Za-z0-9_-]\.md\b")
#: documents of other projects, cited by their own paths
EXTERNAL = {
    "docs/design.md": "ros2/rmw_zenoh's design document",
    "docs/spec.md": "foxglove/ws-protocol's specification",
    "docs/en/releases/1.16.md": "PX4/PX4-Autopilot's v1.16 release notes",
    "docs/en/releases/1.17.md": "PX4/PX4-Autopilot's v1.17 release notes",
    "docs/en/releases/1.18.md": "PX4/PX4-Autopilot's v1.18 release notes",
}
#: files the project writes, named in its docstrings
WRITTEN = {"table.md": "companion report's RMSE table"}
EQ = re.compile(r"docs/paper\.md,? eqs?\. ?\((\d+)\)(?:\s*-\s*\((\d+)\))?")
SECTION = re.compile(r"docs/paper\.md,? §(\d+)")


def _tracked() -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files", "*.py", "*.md", "*.toml", "*.json5", "*.txt", "*.xml"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    # this file names the notes it looks for: it is the checker, not a citation
    return [ROOT / p for p in out if (ROOT / p).is_file() and (ROOT / p) != Path(__file__)]


def _inside(path: Path) -> bool:
    """A file of the repository (``../shared/x.md`` may exist beside a checkout: not ours)."""
    p = path.resolve()
    return p.is_file() and p.is_relative_to(ROOT)


def test_every_cited_document_is_in_the_repository() -> None:
    files = _tracked()
    assert len(files) > 100  # the tree, not an empty listing
    names = {f.name for f in files}  # a path the code builds from parts names its file
    missing: list[str] = []
    for f in files:
        for n, line in enumerate(f.read_text(errors="replace").splitlines(), 1):
            for name in CITED.findall(line):
                if name in EXTERNAL or name in WRITTEN or name.startswith(("http", "//")):
                    continue
                if any(_inside(p) for p in (ROOT / name, f.parent / name)):
                    continue
                if "/" not in name and name in names:
                    continue
                missing.append(f"{f.relative_to(ROOT)}:{n}: {name}")
    assert not missing, "citations of files the repository does not have:\n" + "\n".join(missing)


def test_the_team_notes_outside_the_repository_are_not_cited() -> None:
    """The notes the project started from (PAPER.md, PAPER-NOTES.md, FACTS.md,
    ARCHITECTURE.md) are not shipped: their content is in docs/, in the project's words."""
    gone = re.compile(r"(?<![\w-])(PAPER|PAPER-NOTES|FACTS|ARCHITECTURE)(\.md|\s*§)|\.\./shared/")
    hits = [
        f"{f.relative_to(ROOT)}:{n}"
        for f in _tracked()
        for n, line in enumerate(f.read_text(errors="replace").splitlines(), 1)
        if gone.search(line)
    ]
    assert not hits, hits


def test_paper_citations_name_an_equation_and_a_section_docs_paper_has() -> None:
    doc = (ROOT / "docs" / "paper.md").read_text()
    has_eq = {int(m) for m in re.findall(r"eqs?\. ?\((\d+)\)", doc)}
    for lo, hi in re.findall(r"eqs?\. ?\((\d+)\)\s*-\s*\((\d+)\)", doc):
        has_eq.update(range(int(lo), int(hi) + 1))
    has_section = {int(m) for m in re.findall(r"^## §(\d+)", doc, flags=re.MULTILINE)}
    assert {1, 2, 3, 4, 5, 6} <= has_section, has_section
    bad: list[str] = []
    for f in _tracked():
        if f == ROOT / "docs" / "paper.md":
            continue
        for n, line in enumerate(f.read_text(errors="replace").splitlines(), 1):
            for lo, hi in EQ.findall(line):
                want = range(int(lo), int(hi or lo) + 1)
                if not set(want) <= has_eq:
                    bad.append(f"{f.relative_to(ROOT)}:{n}: eq. ({lo}){f'-({hi})' if hi else ''}")
            for sec in SECTION.findall(line):
                if int(sec) not in has_section:
                    bad.append(f"{f.relative_to(ROOT)}:{n}: §{sec}")
    assert not bad, "docs/paper.md has no such equation or section:\n" + "\n".join(bad)
