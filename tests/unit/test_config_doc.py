"""``config/companion.toml``'s comments are generated from each key's ``doc=``
(companion.config_doc): the committed file fails here when they drift."""

from __future__ import annotations

import glob
from pathlib import Path

import pytest

from companion.config import CONFIG_DIR
from companion.config_doc import COLUMN, WIDTH, commented, main, service_docs
from companion.service.config import DEFAULT_CONFIG, load_service_config

pytestmark = pytest.mark.unit


def test_the_committed_comments_are_the_declared_docs() -> None:
    text = DEFAULT_CONFIG.read_text()
    assert commented(text, service_docs(), str(DEFAULT_CONFIG)) == text, (
        "config/companion.toml's comments differ from the keys' doc=: run "
        "`python -m companion.config_doc` (and edit the doc=, not the comment)"
    )
    assert main(["--check"]) == 0


def test_a_changed_doc_is_a_drift(tmp_path: Path) -> None:
    docs = service_docs()
    docs["telemetry"]["rate_hz"] = "a different text"
    text = DEFAULT_CONFIG.read_text()
    new = commented(text, docs)
    assert new != text
    assert "rate_hz = 20.0                 # a different text\n" in new
    copy = tmp_path / "c.toml"
    copy.write_text(text.replace("# <namespace>/telemetry JSON", "# edited by hand"))
    assert main([str(copy), "--check"]) == 1
    assert main([str(copy)]) == 0
    assert copy.read_text() == text


def test_comments_are_wrapped_and_continuations_replaced() -> None:
    docs = {"t": {"a": "word " * 40, "b": "", "c": "short"}}
    text = "[t]\na = 1  # old\n   # old continuation\nb = [1, 2] # old\n# c = 'x#y'   # old\n"
    out = commented(text, docs).splitlines()
    assert out[0] == "[t]"
    assert out[1].startswith("a = 1" + " " * (COLUMN - 5) + "# word word")
    assert all(len(line) <= WIDTH for line in out)
    assert all(line.startswith(" " * COLUMN + "#   word") for line in out[2:-2])
    assert out[-2] == "b = [1, 2]"
    assert out[-1] == "# c = 'x#y'" + " " * (COLUMN - 11) + "# short"


def test_undeclared_keys_and_tables_are_refused() -> None:
    with pytest.raises(ValueError, match=r"t\.nope is declared nowhere"):
        commented("[t]\nnope = 1\n", {"t": {}})
    with pytest.raises(ValueError, match=r"\[u\] is no table"):
        commented("[u]\n", {"t": {}})
    # prose that looks like a commented-out key is kept
    assert commented("[t]\n# x = y is how a key reads\n", {"t": {}}) == (
        "[t]\n# x = y is how a key reads\n"
    )


@pytest.mark.parametrize(
    "path",
    [
        CONFIG_DIR / "companion.toml",
        CONFIG_DIR / "companion-sim.toml",
        *(Path(p) for p in sorted(glob.glob(str(CONFIG_DIR / "fleet" / "*.toml")))),
    ],
    ids=lambda p: p.name,
)
def test_every_shipped_service_config_loads(path: Path) -> None:
    assert load_service_config(path).namespace
