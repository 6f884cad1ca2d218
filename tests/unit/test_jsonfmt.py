"""companion.io.jsonfmt.dumps: orjson output equals the standard library's."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from companion.io.jsonfmt import dumps, dumps_stdlib

pytestmark = pytest.mark.unit

CASES = [
    {"p_enu_m": np.array([1.0, math.nan, -2.5]), "t_s": 12.25, "ok": True, "n": None},
    {"inf": math.inf, "ninf": -math.inf, "tuple": (1, 2.5), "np_scalar": np.float64(0.1)},
    {"non_contiguous": np.eye(3)[:, 1], "int64": [np.int64(7)], "nested": {"a": [{"b": 1}]}},
    {"matrix": np.arange(6.0).reshape(2, 3), "empty": []},
]


@pytest.mark.parametrize("obj", CASES)
def test_dumps_matches_the_standard_library(obj: dict[str, object]) -> None:
    fast = dumps(obj)
    assert json.loads(fast) == json.loads(dumps_stdlib(obj))
    assert "NaN" not in fast and "Infinity" not in fast  # valid JSON for any reader


def test_strings_are_kept_as_they_are() -> None:
    # (the standard-library fallback rewrites the words NaN / Infinity even inside strings)
    assert json.loads(dumps({"text": "NaN and Infinity"})) == {"text": "NaN and Infinity"}


def test_unserialisable_values_still_fail_clearly() -> None:
    with pytest.raises(TypeError, match="not JSON serialisable"):
        dumps({"x": object()})
