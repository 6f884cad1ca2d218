"""Fast JSON for telemetry, status and the flight log (no I/O, no Zenoh)."""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np
import orjson

_NONFINITE = re.compile(r"-?\bInfinity\b|\bNaN\b")


def _default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple | set | frozenset):
        return list(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


_ORJSON_OPTS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS
_LINE_OPTS = _ORJSON_OPTS | orjson.OPT_APPEND_NEWLINE


def dumps(obj: Any) -> str:
    """JSON text of ``obj``: numpy values converted, NaN/Inf written as ``null``.

    orjson (numpy arrays natively, NaN/Inf as ``null``) runs at 20 Hz on the loop and
    ~500 times a second in the flight-log thread; it was a third of the service's busy
    time with the standard library (measured with py-spy). Objects orjson refuses
    (non-contiguous arrays, exotic types) go through the standard encoder.
    """
    try:
        return orjson.dumps(obj, default=_default, option=_ORJSON_OPTS).decode()
    except TypeError:
        return dumps_stdlib(obj)


def dumps_line(obj: Any) -> bytes:
    """:func:`dumps` as one newline-terminated line of UTF-8 (the flight log's pipe to its
    process, :mod:`companion.log.process`): orjson appends the newline itself (no copy),
    and neither encoder ever writes a raw newline inside JSON, so a line is one object."""
    try:
        return orjson.dumps(obj, default=_default, option=_LINE_OPTS)
    except TypeError:
        return (dumps_stdlib(obj) + "\n").encode()


def dumps_stdlib(obj: Any) -> str:
    """:func:`dumps` with the standard library (the fallback, and the reference in tests)."""
    text = json.dumps(obj, separators=(",", ":"), default=_default)
    return _NONFINITE.sub("null", text) if ("NaN" in text or "Infinity" in text) else text
