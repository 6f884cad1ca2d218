"""The soak's trend test (benchmarks/soak.py ``trend``): a steady rise is found, a few
stalled windows are not a trend, a flat series is not."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.soak import LATENESS_RISE_FLOOR_MS, _log_stops, trend

pytestmark = pytest.mark.unit


def _series(n: int, hours: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, hours, n)
    y = 0.16 + 0.03 * rng.standard_normal(n)  # p99 lateness ms, as measured on this VM
    return x, y


@pytest.mark.parametrize("seed", range(5))
def test_a_steady_rise_is_upward(seed: int) -> None:
    x, y = _series(60, 1.0, seed)
    y = y + 2.0 * x  # +2 ms over the hour: a leak slowing every tick
    r = trend(x, y, 1.0, LATENESS_RISE_FLOOR_MS)
    assert r["upward"], r
    assert r["ci95_per_h"][0] < 2.0 < r["ci95_per_h"][1], r


@pytest.mark.parametrize("seed", range(5))
def test_flat_is_not_upward(seed: int) -> None:
    x, y = _series(60, 1.0, seed)
    r = trend(x, y, 1.0, LATENESS_RISE_FLOOR_MS)
    assert not r["upward"], r
    assert abs(r["slope_per_h"]) < 0.1, r


@pytest.mark.parametrize("seed", range(5))
def test_stalled_windows_near_the_end_are_not_a_trend(seed: int) -> None:
    """The CI soak's failure on a shared machine: 3 minutes, 11 points, the last few hit
    by host stalls (p99 several times the rest). Least squares called that a rise."""
    hours = 3.0 / 60.0
    x, y = _series(11, hours, seed)
    y[[7, 9, 10]] = [0.9, 1.1, 0.8]
    r = trend(x, y, hours, LATENESS_RISE_FLOOR_MS)
    assert not r["upward"], r
    ls = np.polyfit(x, y, 1)[0] * hours
    assert ls > 0.2  # ... where the least-squares rise is the size CI once flagged


def test_a_rise_below_the_floor_is_not_upward() -> None:
    """Significant but immaterial: +0.5 ms over the run with almost no noise."""
    x = np.linspace(0.0, 1.0, 60)
    y = 0.16 + 0.5 * x + 1e-4 * np.sin(np.arange(60))
    r = trend(x, y, 1.0, LATENESS_RISE_FLOOR_MS)
    assert r["ci95_per_h"][0] > 0.0 and not r["upward"], r


def test_too_few_points() -> None:
    r = trend([0.0, 1.0], [1.0, 2.0], 1.0, 1.0)
    assert not r["upward"] and r["points"] == 2


def test_a_log_that_has_not_begun_is_not_a_stop() -> None:
    """The flight log's writer process says ``starting`` until its first report (issue 23):
    telemetry queued at start-up can carry it, and it is not a stop; every later state
    other than writing is."""
    events = [(1.0, "starting", ""), (2.0, "writing", ""), (3.0, "stopped", "no room")]
    assert _log_stops(events) == [(3.0, "stopped", "no room")]
    assert _log_stops([(1.0, "writing", ""), (2.0, "starting", "")]) == [(2.0, "starting", "")]
    assert _log_stops([(1.0, "starting", "")]) == []  # never wrote: the size checks catch it
