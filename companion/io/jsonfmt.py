"""Fast JSON for telemetry, status and the flight log (no I/O, no Zenoh)."""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np

_NONFINITE = re.compile(r"-?\bInfinity\b|\bNaN\b")


def _default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple | set | frozenset):
        return list(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def dumps(obj: Any) -> str:
    """JSON text of ``obj``: numpy values converted, NaN/Inf written as ``null``.

    One C-speed ``json.dumps`` plus a regex over its output instead of a Python walk of
    the message (this runs at 20 Hz on the loop and ~500 times a second in the flight-log
    thread). A string value spelling the words NaN or Infinity would be changed too; the
    service writes none.
    """
    text = json.dumps(obj, separators=(",", ":"), default=_default)
    return _NONFINITE.sub("null", text) if ("NaN" in text or "Infinity" in text) else text
