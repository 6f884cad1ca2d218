"""The robustness envelope's bookkeeping (issue "Honest numbers" item 6)."""

from __future__ import annotations

import pytest

from benchmarks.envelope import SWEEPS, limits, variation

pytestmark = pytest.mark.unit


def _rows(config: str, sweep: str, success: dict[float, float]) -> list[dict]:
    return [
        {"config": config, "sweep": sweep, "value": v, "success": s, "rmse_cm": 1.0 + v}
        for v, s in success.items()
    ]


def test_the_limits_are_the_contiguous_range_around_the_nominal_world() -> None:
    rows = _rows("paper/rates", "mass", {-30.0: 0.0, -15.0: 1.0, 0.0: 1.0, 15.0: 1.0, 30.0: 0.5})
    rows += _rows("paper/rates", "delay", {0.0: 1.0, 10.0: 1.0, 20.0: 0.0, 30.0: 1.0})
    rows += _rows("px4/position", "mass", {-30.0: 1.0, 0.0: 0.0, 30.0: 1.0})
    rows += _rows("paper/rates", "inner", {0.0: 0.0, 0.5: 1.0, 1.0: 1.0})
    lim = limits(rows)
    assert lim["paper/rates"]["mass"] == [-15.0, 15.0]
    # a success beyond a failure does not count: the range is contiguous
    assert lim["paper/rates"]["delay"] == [0.0, 10.0]
    assert lim["paper/rates"]["inner"] == [0.5, 1.0]  # nominal: the tuned inner loop
    assert lim["px4/position"]["mass"] == [None, None]


def test_each_sweep_changes_its_own_part_of_the_world() -> None:
    assert variation("mass", -30.0, 0.055).mass_scale == pytest.approx(0.7)
    assert variation("delay", 20.0, 0.055).added_delay_s == pytest.approx(0.02)
    assert variation("motor", 110.0, 0.055).motor_lag_scale == pytest.approx(2.0)
    assert variation("inner", 0.0, 0.055).inner_blend == 0.0
    assert variation("wind", 4.0, 0.055).wind_enu_m_s == (4.0, 0.0, 0.0)
    assert variation("gust", 6.0, 0.055).gust_peak_m_s == 6.0
    assert set(SWEEPS) == {"mass", "delay", "motor", "inner", "wind", "gust"}
    with pytest.raises(ValueError):
        variation("rain", 1.0, 0.055)
