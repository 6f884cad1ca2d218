"""Zenoh key-expression checks without importing Zenoh, so settings modules stay pure.

Follows Zenoh's rules for a canonical key expression (``zenoh.KeyExpr(key)`` accepts it):
chunks separated by ``/``, none empty (so no leading, trailing or double ``/``); ``*`` and
``**`` only as whole chunks, or ``$*`` (a wildcard for part of a chunk) inside one; no
``#`` or ``?``; canonical order (``**/**`` and ``**/*`` are refused, as Zenoh does). Stricter
than Zenoh in one respect: whitespace is refused too, since a key with a space or a tab in a
config file is a typo, not a topic. The reasons read like Zenoh's own messages.
"""

from __future__ import annotations

import itertools


def key_expr_error(key: str) -> str | None:
    """Why ``key`` is not a canonical Zenoh key expression, or ``None`` if it is one."""

    def bad(reason: str) -> str:
        return f"Invalid Key Expr `{key}`: {reason}"

    chunks = key.split("/")
    if any(not chunk for chunk in chunks):
        return bad("empty chunks are forbidden, as well as leading and trailing slashes")
    if "#" in key or "?" in key:
        return bad("`#` and `?` are forbidden characters")
    if any(c.isspace() for c in key):
        return bad("whitespace is forbidden")
    for chunk in chunks:
        if chunk in ("*", "**"):
            continue
        if chunk == "$*":
            return bad("`$*` alone must be replaced by `*` to reach canon-form")
        for i, c in enumerate(chunk):
            if c == "*" and (i == 0 or chunk[i - 1] != "$"):
                return bad("`*` may only be preceded by `/` or `$`")
            if c == "$" and chunk[i - 2 : i] == "$*":
                return bad("`$` is not allowed after `$*`")
            if c == "$" and chunk[i + 1 : i + 2] != "*":
                return bad("`$` is only allowed in `$*`")
    for first, second in itertools.pairwise(chunks):
        if (first, second) == ("**", "**"):
            return bad("`**/**` must be replaced by `**` to reach canon-form")
        if (first, second) == ("**", "*"):
            return bad("`**/*` must be replaced by `*/**` to reach canon-form")
    return None
