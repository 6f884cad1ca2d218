"""``config/companion.toml``'s comments, generated from the ``doc=`` of each key's
declaration (:mod:`companion.params`), so a key is documented once::

    python -m companion.config_doc            # rewrite config/companion.toml
    python -m companion.config_doc --check    # exit 1 when its comments drifted

The file's values, key order, blank lines, table headers and the comment lines at column 0
(its header, the headings of groups of keys) are kept as written. Each ``key = value``
line, and each ``# key = value`` (a commented-out example of a declared key), gets the
key's doc as its comment, wrapped at :data:`WIDTH`; the indented comment lines that
continued the old comment are replaced. A key of the file that no settings class declares
is an error. ``tests/unit/test_config_doc.py`` fails when the committed file drifts.
"""

from __future__ import annotations

import argparse
import re
import sys
import textwrap
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path

from companion.mocap_config import BODY_KEY
from companion.params import file_keys
from companion.service.config import DEFAULT_CONFIG, TABLES

#: Comments start in this column (0-based) when the ``key = value`` before them is shorter.
COLUMN = 31
#: Lines are wrapped at this width (a longer value is left whole).
WIDTH = 100

_TABLE = re.compile(r"^\[(\w+)\]")
_KEY = re.compile(r"^(# )?(\w+) = (.*)$")
_CONTINUED = re.compile(r"^\s+#")


def service_docs() -> dict[str, dict[str, str]]:
    """The doc of every key of each table of the service config (:func:`load_service_config
    <companion.service.config.load_service_config>`), by table and TOML key."""
    docs = {name: {k: p.doc for k, p in file_keys(cls).items()} for name, cls in TABLES.items()}
    docs["mocap"]["body"] = BODY_KEY.doc
    return docs


def _split_value(rest: str) -> str:
    """The TOML value at the start of ``rest`` (what follows ``key = ``), without its
    comment: the shortest prefix before a ``#`` that parses."""
    for at in (i for i, ch in enumerate(rest) if ch == "#"):
        try:
            tomllib.loads(f"v = {rest[:at]}")
        except tomllib.TOMLDecodeError:
            continue
        return rest[:at].rstrip()
    return rest.rstrip()


def _commented(line: str, doc: str) -> list[str]:
    """``line`` (a ``key = value``) with ``doc`` as its comment, wrapped."""
    if not doc:
        return [line]
    lead = line.ljust(COLUMN) if len(line) < COLUMN else f"{line}  "
    return textwrap.wrap(
        doc,
        WIDTH,
        initial_indent=f"{lead}# ",
        subsequent_indent=" " * COLUMN + "#   ",
        break_long_words=False,
        break_on_hyphens=False,
    )


def commented(text: str, docs: Mapping[str, Mapping[str, str]], source: str = "") -> str:
    """``text`` (a TOML file) with each key's comment regenerated from ``docs`` (table ->
    TOML key -> doc; module docstring). Raises ``ValueError`` naming a key or table that
    ``docs`` does not know."""
    out: list[str] = []
    table: str | None = None
    continuing = False
    for number, line in enumerate(text.splitlines(), 1):
        header = _TABLE.match(line)
        key = _KEY.match(line)
        if continuing and _CONTINUED.match(line):
            continue
        continuing = False
        if header is not None:
            table = header.group(1)
            if table not in docs:
                raise ValueError(f"{source}:{number}: [{table}] is no table of the service")
            out.append(line)
        elif key is not None and table is not None:
            example, name, rest = key.groups()
            known = docs[table]
            if name not in known:
                if example:  # prose that happens to look like a key: kept
                    out.append(line)
                    continue
                raise ValueError(f"{source}:{number}: {table}.{name} is declared nowhere")
            out.extend(_commented(f"{example or ''}{name} = {_split_value(rest)}", known[name]))
            continuing = True
        else:
            out.append(line)
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m companion.config_doc", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("path", nargs="?", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--check", action="store_true", help="only say whether it drifted")
    args = parser.parse_args(argv)
    text = args.path.read_text()
    new = commented(text, service_docs(), str(args.path))
    if args.check:
        if new != text:
            print(
                f"{args.path}: comments differ from the keys' doc= (run python -m "
                "companion.config_doc)",
                file=sys.stderr,
            )
            return 1
        return 0
    args.path.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
